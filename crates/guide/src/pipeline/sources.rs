//! Where perception and the proposal come from, and their names for reports.

use super::*;

/// Where the panoptic frame comes from.
pub enum PerceptionSource {
    /// The panoptic network with its post-processing (and traffic-light classifier if set).
    Learned(Box<Panoptic>),
    /// The simulator's exact labels, instances and light states: privileged, live simulator
    /// frames only; perfect perception, so that the other stages can be judged before a
    /// perception model exists.
    GroundTruth,
}

impl PerceptionSource {
    pub fn describe(&self) -> &'static str {
        match self {
            PerceptionSource::Learned(_) => "learned (panoptic network)",
            PerceptionSource::GroundTruth => "ground truth (privileged: the simulator's labels)",
        }
    }
}

/// Where the four logits the shield judges come from: a policy's own logits, or, for a
/// deterministic proposer, [`baseline_logits`] of its choice. The trained policies read the
/// simulator's vector state, so recorded frames get the constant FORWARD until an image
/// policy exists.
pub enum Proposer {
    /// A simulator baseline (`wayguard_sim::policy::baseline`, the heuristic planner in the
    /// demo) or a trained policy on the simulator's vector state: privileged, it reads the
    /// world's exact state; live simulator frames only. A policy with logits gives them to the
    /// shield and is told the executed action.
    Planner(Box<dyn EgoPolicy>),
    /// A trained policy (or baseline) reading the learned observation source: the road users
    /// and the signal come from this frame's perception, tracked between frames
    /// ([`crate::perceived`]); the route and the person's own motion from navigation. Live
    /// simulator frames only (the route comes from the simulator's map).
    Perceiving {
        policy: Box<dyn EgoPolicy>,
        tracker: ActorTracker,
    },
    /// FORWARD every frame, for recorded frames where nothing else can propose: the shield
    /// alone then decides when to stop or turn.
    Forward,
}

impl Proposer {
    /// The simulator policy behind the proposals, if any.
    pub(super) fn policy_mut(&mut self) -> Option<&mut Box<dyn EgoPolicy>> {
        match self {
            Proposer::Planner(p) | Proposer::Perceiving { policy: p, .. } => Some(p),
            Proposer::Forward => None,
        }
    }

    pub fn describe(&self) -> String {
        match self {
            Proposer::Planner(p) if p.name() == "learned" => {
                "trained policy on the simulator's vector state (privileged: reads the simulator's world)"
                    .into()
            }
            Proposer::Planner(p) => format!(
                "{} planner (privileged: reads the simulator's world)",
                p.name()
            ),
            Proposer::Perceiving { policy, .. } => format!(
                "{} policy on the learned observation (road users and signal from perception, route from navigation)",
                if policy.name() == "learned" {
                    "trained"
                } else {
                    policy.name()
                }
            ),
            Proposer::Forward => {
                "constant FORWARD (no policy reads camera images yet; the shield decides)".into()
            }
        }
    }
}

/// The sources each stage uses, in words for reports.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Sources {
    pub perception: String,
    pub forecast: String,
    pub proposal: String,
}
