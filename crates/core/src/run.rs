//! Run directories: where a trainer (perception, forecast, policy) keeps its config, its
//! metadata, its curves, its checkpoint and its best model, and the rules that keep a run from
//! being lost: a previous run is never overwritten, `--resume` needs a checkpoint, a
//! checkpoint is complete when its state file exists, and every file is written atomically.
//! The deep-learning parts of a checkpoint (weights, optimiser state) are the trainers'.

use crate::output::write_atomic;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error("{path}: {message}")]
    Io { path: String, message: String },
    #[error("{path}: {message}")]
    RunDir { path: String, message: String },
    #[error(transparent)]
    Output(#[from] crate::output::OutputError),
}

fn io_err(path: &Path) -> impl Fn(std::io::Error) -> RunError + '_ {
    move |e| RunError::Io {
        path: path.display().to_string(),
        message: e.to_string(),
    }
}

/// Expands a leading `~/` to `$HOME`, so configs can name the cache directory portably.
pub fn expand_home(p: &Path) -> PathBuf {
    match (p.strip_prefix("~"), std::env::var_os("HOME")) {
        (Ok(rest), Some(home)) => PathBuf::from(home).join(rest),
        _ => p.to_path_buf(),
    }
}

/// The commit of the git checkout in the working directory, with `-dirty` when its tree has
/// uncommitted changes, so a run's `run.json` or a model's manifest never claims a cleaner
/// provenance than it had.
pub fn git_commit() -> String {
    let git = |args: &[&str]| {
        std::process::Command::new("git")
            .args(args)
            .output()
            .ok()
            .filter(|o| o.status.success())
            .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_owned())
    };
    match git(&["rev-parse", "HEAD"]) {
        Some(sha) => match git(&["status", "--porcelain", "--untracked-files=no"]) {
            Some(s) if s.is_empty() => sha,
            _ => format!("{sha}-dirty"),
        },
        None => "unknown (not run inside a git checkout)".into(),
    }
}

/// Where a run keeps its files.
pub struct RunDir {
    pub root: PathBuf,
}

/// The files and folders a trainer writes into a run directory (the perception, forecast and
/// policy trainers share the layout; the forecaster's centroid-GRU baseline writes
/// `curves.csv` and its model into a folder of its own). Any of them means the directory
/// holds a run; `--force` removes exactly these and leaves everything else (a leg's
/// `recipe.sh`, notes) where it is.
const RUN_FILES: [&str; 9] = [
    "config.toml",
    "run.json",
    "curves.csv",
    "validation.jsonl",
    "checkpoint",
    "best.safetensors",
    "policy.safetensors",
    "command.txt",
    "centroid_gru.safetensors",
];

/// How a trainer begins in its run directory, as [`RunDir::prepare`] decided.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RunStart {
    /// No run there (or `--force` removed it): start one.
    Fresh,
    /// Continue from the run's checkpoint.
    Resume,
}

impl RunDir {
    /// Decides, before any work, whether a trainer starts or resumes here, and refuses the
    /// two ways of losing work: starting over a previous run (its best model and checkpoint
    /// would be overwritten) and `resume` where there is no checkpoint (the run would
    /// silently start from scratch). `force` discards a previous run's files (only those of
    /// [`RUN_FILES`]) and starts afresh. The directory is made if missing.
    pub fn prepare(&self, resume: bool, force: bool) -> Result<RunStart, RunError> {
        crate::output::dir(&self.root)?;
        let refuse = |message: String| RunError::RunDir {
            path: self.root.display().to_string(),
            message,
        };
        let found: Vec<&str> = RUN_FILES
            .into_iter()
            .filter(|f| self.root.join(f).exists())
            .collect();
        match (resume, force) {
            (true, true) => Err(refuse(
                "--resume continues the run and --force discards it: give one".into(),
            )),
            (true, false) if self.checkpoint_state().is_file() => Ok(RunStart::Resume),
            (true, false) if found.is_empty() => Err(refuse(
                "--resume: no run here to resume (no checkpoint/state.json); leave out \
                 --resume to start one"
                    .into(),
            )),
            (true, false) => Err(refuse(format!(
                "--resume: the run here ({}) stopped before its first checkpoint \
                 (checkpoint/state.json), so there is nothing to resume; start it again with \
                 --force",
                found.join(", ")
            ))),
            (false, _) if found.is_empty() => Ok(RunStart::Fresh),
            (false, false) => Err(refuse(format!(
                "holds a previous run ({}); give --resume to continue it, another --run-dir \
                 to start a new one, or --force to discard it and start again",
                found.join(", ")
            ))),
            (false, true) => {
                for f in found {
                    let path = self.root.join(f);
                    let removed = if path.is_dir() {
                        std::fs::remove_dir_all(&path)
                    } else {
                        std::fs::remove_file(&path)
                    };
                    removed.map_err(|e| RunError::RunDir {
                        path: path.display().to_string(),
                        message: format!("--force cannot remove it: {e}"),
                    })?;
                }
                Ok(RunStart::Fresh)
            }
        }
    }

    pub fn checkpoint_model(&self) -> PathBuf {
        self.root.join("checkpoint").join("model.safetensors")
    }
    pub fn checkpoint_optim(&self) -> PathBuf {
        self.root.join("checkpoint").join("optim.bpk")
    }
    /// The checkpoint's weights in burnpack form, which (unlike safetensors) keeps every
    /// parameter's id: AdamW's moments are keyed by parameter id, so resuming from the ids of
    /// a fresh network would silently restart the moments.
    pub fn resume_weights(&self) -> PathBuf {
        self.root.join("checkpoint").join("model.bpk")
    }
    pub fn checkpoint_state(&self) -> PathBuf {
        self.root.join("checkpoint").join("state.json")
    }
    pub fn best_model(&self) -> PathBuf {
        self.root.join("best.safetensors")
    }
    pub fn curves(&self) -> PathBuf {
        self.root.join("curves.csv")
    }
    pub fn validation(&self) -> PathBuf {
        self.root.join("validation.jsonl")
    }
}

/// The checkpoint's bookkeeping, written last so that a checkpoint is complete when it exists.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct CheckpointState {
    /// Steps completed.
    pub step: u64,
    pub wall_s: f64,
    pub skipped_total: u64,
    pub best_metric: Option<f64>,
}

/// Metadata of the run, written once at the start.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct RunInfo {
    pub seed: u64,
    pub git_commit: String,
    pub started_unix_s: u64,
    pub config_file: String,
}

impl RunDir {
    /// Starts a fresh run: the config as given, `run.json` (seed, commit, start time) and the
    /// curves file with its header.
    pub fn start(
        &self,
        config_text: &str,
        seed: u64,
        git_commit: &str,
        curves_header: &str,
    ) -> Result<(), RunError> {
        write_atomic(&self.root.join("config.toml"), config_text.as_bytes())?;
        let info = RunInfo {
            seed,
            git_commit: git_commit.to_owned(),
            started_unix_s: std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map(|d| d.as_secs())
                .unwrap_or(0),
            config_file: "config.toml".into(),
        };
        write_atomic(
            &self.root.join("run.json"),
            serde_json::to_string_pretty(&info)
                .expect("serialises")
                .as_bytes(),
        )?;
        Ok(write_atomic(&self.curves(), curves_header.as_bytes())?)
    }

    /// On resume: drops the curve and validation rows logged after the checkpoint's step
    /// (by an interrupted run), since those steps run again.
    pub fn trim_logs_after(&self, step: u64) -> Result<(), RunError> {
        keep_rows_up_to(&self.curves(), step, |line| {
            line.split(',').next()?.parse().ok()
        })?;
        keep_rows_up_to(&self.validation(), step, |line| {
            serde_json::from_str::<serde_json::Value>(line).ok()?["step"].as_u64()
        })
    }
}

/// Rewrites a log (atomically) without the rows whose step is after `step`; rows without a
/// step (the CSV header) stay. A missing log is left missing.
fn keep_rows_up_to(
    path: &Path,
    step: u64,
    step_of: impl Fn(&str) -> Option<u64>,
) -> Result<(), RunError> {
    let text = match std::fs::read_to_string(path) {
        Ok(text) => text,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        Err(e) => return Err(io_err(path)(e)),
    };
    let kept: String = text
        .lines()
        .filter(|line| step_of(line).is_none_or(|s| s <= step))
        .flat_map(|line| [line, "\n"])
        .collect();
    if kept.len() == text.len() {
        return Ok(());
    }
    Ok(write_atomic(path, kept.as_bytes())?)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn temp_run(name: &str) -> RunDir {
        let root =
            std::env::temp_dir().join(format!("wayguard-rundir-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        RunDir { root }
    }

    #[test]
    fn a_previous_run_is_never_overwritten_and_resume_needs_a_checkpoint() {
        let run = temp_run("prepare");
        // A leg's folder that holds only its recipe is no run: it starts.
        std::fs::create_dir_all(&run.root).unwrap();
        std::fs::write(run.root.join("recipe.sh"), "# how the data was made\n").unwrap();
        assert_eq!(run.prepare(false, false).unwrap(), RunStart::Fresh);
        let e = run.prepare(true, false).unwrap_err().to_string();
        assert!(e.contains("no run here to resume"), "{e}");
        // A run that started: refused without --resume or --force, and --resume finds no
        // checkpoint yet.
        run.start("seed = 1\n", 1, "abc", "step\n").unwrap();
        let e = run.prepare(false, false).unwrap_err().to_string();
        assert!(
            e.contains("holds a previous run") && e.contains("run.json"),
            "{e}"
        );
        assert!(e.contains("--resume") && e.contains("--force"), "{e}");
        let e = run.prepare(true, false).unwrap_err().to_string();
        assert!(e.contains("before its first checkpoint"), "{e}");
        // With a checkpoint it resumes; --force discards the run and keeps the recipe.
        write_atomic(&run.checkpoint_state(), b"{}").unwrap();
        write_atomic(&run.best_model(), b"weights").unwrap();
        assert_eq!(run.prepare(true, false).unwrap(), RunStart::Resume);
        assert!(run.prepare(true, true).is_err());
        assert_eq!(run.prepare(false, true).unwrap(), RunStart::Fresh);
        assert!(!run.best_model().exists() && !run.checkpoint_state().exists());
        assert!(!run.root.join("run.json").exists());
        assert!(run.root.join("recipe.sh").is_file());
        let _ = std::fs::remove_dir_all(&run.root);
    }

    #[test]
    fn a_run_dir_that_is_a_file_is_named_as_one() {
        let run = temp_run("file");
        std::fs::write(&run.root, "not a folder").unwrap();
        let e = run.prepare(false, false).unwrap_err().to_string();
        assert!(e.ends_with("is a file, not a directory"), "{e}");
        let _ = std::fs::remove_file(&run.root);
    }
}
