//! Helpers every command shares: progress bars, sizes on the command line, config files
//! with their built-in defaults, the git commit a run records, and the rollout summary that
//! `sim run` and the shielded runs print.

use anyhow::{Context, Result, bail};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use std::path::{Path, PathBuf};
use wayguard_eval::rollout::RolloutSummary;

/// A fraction as a percentage with its sign: `0.253` -> `25.3 %`.
pub(crate) fn pct(x: f64) -> String {
    format!("{:.1} %", 100.0 * x)
}

/// The bar of a run over `len` items, named `what`; `hidden` (under `--json`) draws nothing.
pub(crate) fn progress(len: u64, what: &str, hidden: bool) -> ProgressBar {
    let bar = self::bar(len, "{msg} [{bar:30}] {pos}/{len} ({eta} left)", hidden);
    bar.set_message(what.to_owned());
    bar
}

/// Parses WIDTHxHEIGHT.
pub(crate) fn parse_size(text: &str) -> Result<(usize, usize)> {
    let (w, h) = text
        .split_once('x')
        .with_context(|| format!("--size must look like 512x260, got `{text}`"))?;
    let (w, h): (usize, usize) = (
        w.trim()
            .parse()
            .with_context(|| format!("--size: bad width `{w}`"))?,
        h.trim()
            .parse()
            .with_context(|| format!("--size: bad height `{h}`"))?,
    );
    if !(16..=4096).contains(&w) || !(16..=4096).contains(&h) {
        bail!("--size: sides must lie in 16..4096 px, got {w}x{h}");
    }
    Ok((w, h))
}

pub(crate) fn print_summary(s: &RolloutSummary) {
    println!(
        "scenario {}  policy {}  episodes {}  seed {}",
        s.scenario, s.policy, s.episodes, s.seed
    );
    println!(
        "  success rate              {:>9}  (95 % CI {} - {})",
        pct(s.success_rate),
        pct(s.success_rate_ci95.0),
        pct(s.success_rate_ci95.1)
    );
    println!("  timeout rate              {:>9}", pct(s.timeout_rate));
    let c = &s.collisions_per_episode;
    println!(
        "  collisions per episode    {:>9.3}  (95 % CI {:.3} - {:.3})",
        c.mean,
        c.lo95.max(0.0),
        c.hi95
    );
    println!(
        "  collision-episode rate    {:>9}  (95 % CI {} - {}; with a vehicle {}, 95 % CI {} - {})",
        pct(s.collision_episode_rate),
        pct(s.collision_episode_rate_ci95.0),
        pct(s.collision_episode_rate_ci95.1),
        pct(s.vehicle_collision_episode_rate),
        pct(s.vehicle_collision_episode_rate_ci95.0),
        pct(s.vehicle_collision_episode_rate_ci95.1)
    );
    println!(
        "  mean episode length       {:>9.1}  decisions ({:.1} s)",
        s.mean_episode_length, s.mean_episode_length_s
    );
    println!("  mean reward               {:>9.2}", s.mean_reward);
    println!(
        "  cost per episode          {:>9.2}  (decisions with: collision {:.2}, curb {:.2}, red crossing {:.2}, unsafe proximity {:.2})",
        s.cost.total,
        s.cost.collision,
        s.cost.curb_encroachment,
        s.cost.red_crossing,
        s.cost.unsafe_proximity
    );
    println!("  distance walked           {:>9.2}  km", s.km_walked);
    println!(
        "  TTC conflicts per km      {:>9.2}  (upper 95 % {:.2}; {} events)",
        s.ttc_conflicts_per_km, s.ttc_conflicts_per_km_upper95, s.ttc.events
    );
    println!(
        "    with vehicles           {:>9.2}  (upper 95 % {:.2}; {} events)",
        s.vehicle_ttc_conflicts_per_km,
        s.vehicle_ttc_conflicts_per_km_upper95,
        s.vehicle_ttc.events
    );
    println!(
        "  PET conflicts per km      {:>9.2}  (upper 95 % {:.2}; {} events)",
        s.pet_conflicts_per_km, s.pet_conflicts_per_km_upper95, s.pet.events
    );
}

pub(crate) fn bar(len: u64, template: &str, hidden: bool) -> ProgressBar {
    let b = ProgressBar::new(len);
    b.set_style(
        ProgressStyle::with_template(template)
            .expect("valid template")
            .progress_chars("=> "),
    );
    if hidden {
        b.set_draw_target(ProgressDrawTarget::hidden());
    }
    b
}

/// The text of a training config and the name its errors give: the user's file, or the
/// built-in default.
pub(crate) fn config_text(
    path: Option<&Path>,
    default_name: &str,
    default_text: &str,
) -> Result<(PathBuf, String)> {
    Ok(match path {
        Some(p) => (
            p.to_path_buf(),
            std::fs::read_to_string(p).with_context(|| format!("{}: cannot read", p.display()))?,
        ),
        None => (PathBuf::from(default_name), default_text.to_owned()),
    })
}

/// Shipping a trained model: the f16 file that is scored, and its manifest
/// ([`wayguard_core::manifest`]). Shared by `eval perception`, `eval forecast` and `eval policy`.
#[derive(clap::Args)]
pub struct ShipArgs {
    /// Before scoring, write the model(s) as f16 into this folder and score those files; with
    /// --manifest-from, also manifest.json (config, data recipe, seed, steps, wall time, git
    /// commit, the metrics of this evaluation).
    #[arg(long)]
    pub ship: Option<PathBuf>,
    /// Run directory whose run.json, config.toml and checkpoint state go into the manifest.
    #[arg(long, requires = "ship")]
    pub manifest_from: Option<PathBuf>,
    /// Text file with the exact commands that made the data (copied into the manifest).
    #[arg(long, requires = "ship")]
    pub recipe: Option<PathBuf>,
    /// Ship only if the model scores higher on this metric (miou or pq) than the model already
    /// in the --ship folder, both scored here on the same frames; otherwise leave the folder as
    /// it is.
    #[arg(long, requires = "ship", value_parser = ship_metric)]
    pub only_if_better: Option<wayguard_eval::ship::ShipMetric>,
    /// A note on the leg for the ledger (what happened to it that its run directory does not
    /// say, e.g. a schedule changed on resume).
    #[arg(long, requires = "manifest_from")]
    pub leg_note: Option<String>,
}

fn ship_metric(s: &str) -> Result<wayguard_eval::ship::ShipMetric, String> {
    s.parse()
}

impl ShipArgs {
    /// Checks the --ship folder before the scoring that fills it.
    pub fn check(&self) -> Result<()> {
        match &self.ship {
            Some(dir) => wayguard_core::output::dir(dir).context("--ship"),
            None => Ok(()),
        }
    }

    /// What the manifest records of where the model came from.
    pub fn provenance(&self) -> wayguard_core::manifest::Provenance {
        wayguard_core::manifest::Provenance {
            command: std::env::args().collect::<Vec<_>>().join(" "),
            run: self.manifest_from.clone(),
            recipe: self.recipe.clone(),
        }
    }
}
