//! wayguard-eval: everything that judges the pipeline: episode rollouts and their summaries,
//! interval statistics (Wilson, exact Poisson, normal means, percentile bootstrap),
//! throughput benchmarks, and the perception metrics that must agree with the public tools:
//! mIoU (cityscapesScripts), PQ/SQ/DQ (panopticapi `pq_compute`), AP@0.5 (COCO
//! interpolation), the COCO panoptic file format and a report with Markdown tables, a
//! folder of images through the network to those formats ([`predictions`]), the
//! guide's watchdog against corrupted camera frames ([`watchdog`]), the local world model's
//! tracks against the simulator's road users ([`tracking`]), the deployed pipeline in
//! closed loop ([`pipeline`]), table 5.4 for one policy however its decisions are executed
//! ([`policy_eval`]), the shield ablation ([`ablation`]), every table of the report in one run with its charts
//! and the comparison of two runs ([`suite`], [`chart`]), and shipping trained models into
//! the models folder, perception only when it scores higher ([`ship`]).
//!
//! It depends on every stage crate (core, sim, render, datagen, shield, vision, forecast,
//! track, rl, guide); no stage depends on it, only the CLI.

pub mod ablation;
pub mod ap;
pub mod bench;
pub mod chart;
pub mod coco_panoptic;
pub mod forecast;
pub mod panoptic;
pub mod perception;
pub mod pipeline;
pub mod plot;
pub mod policy_eval;
pub mod predictions;
pub mod report;
pub mod rollout;
pub mod segmentation;
pub mod shielded;
pub mod ship;
pub mod stats;
pub mod suite;
pub mod tracking;
pub mod watchdog;
