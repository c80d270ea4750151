//! wayguard-nn: the deep-learning plumbing every trained stage shares (perception, forecast,
//! the policy), on burn. It owns seeded initialisation under one lock on burn's device
//! generators ([`seeded_init`]), the resumable part of a checkpoint (weights with their
//! parameter ids, the optimiser state, and the state file written last: [`save_resume_state`],
//! [`load_resume_weights`]), and the one-sentence account of why a weights file does not fit
//! a network ([`misfit`]). It depends on `wayguard-core` (run directories, atomic writes) and
//! burn; the trainers in `wayguard-vision`, `wayguard-forecast` and `wayguard-rl` depend on it.

use burn::module::Module;
use burn::store::ApplyError;
use burn::store::ApplyResult;
use burn::tensor::Device;
use std::path::Path;
use wayguard_core::output::write_atomic;
use wayguard_core::run::{CheckpointState, RunDir};

#[derive(Debug, thiserror::Error)]
pub enum ResumeError {
    #[error("{path}: {message}")]
    Io { path: String, message: String },
    /// A checkpoint that does not fit the configured network.
    #[error("{path}: {message}")]
    Fit { path: String, message: String },
    #[error(transparent)]
    Output(#[from] wayguard_core::output::OutputError),
}

fn io_err(path: &Path) -> impl Fn(std::io::Error) -> ResumeError + '_ {
    move |e| ResumeError::Io {
        path: path.display().to_string(),
        message: e.to_string(),
    }
}

/// Holds the process's lock on burn's device generators. burn keeps one generator per device,
/// shared by every thread, so two threads that seed and then initialise at once (parallel
/// tests, or a program training two models) interleave their draws and neither result is
/// reproducible. Every seeded initialisation takes it ([`seeded_init`]); code that draws
/// from a device generator without seeding (tests) takes it around the draw.
pub fn device_rng_lock() -> std::sync::MutexGuard<'static, ()> {
    static LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());
    LOCK.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

/// Seeds `device` and runs `init` under [`device_rng_lock`].
pub fn seeded_init<T>(device: &Device, seed: u64, init: impl FnOnce() -> T) -> T {
    let _guard = device_rng_lock();
    device.seed(seed);
    init()
}

/// The resumable part of a checkpoint, after the crate's own model file: weights with their
/// parameter ids, the optimizer, and the state file last. A crash in between leaves the
/// previous state file, which then points at weights one checkpoint newer than its step;
/// resuming repeats a few steps but loses nothing.
pub fn save_resume_state<M: Module>(
    run: &RunDir,
    net: &M,
    optim: &burn::optim::ModuleOptimizer,
    state: &CheckpointState,
) -> Result<(), ResumeError> {
    save_resume_weights(net, &run.resume_weights())?;
    let optim_path = run.checkpoint_optim();
    let bytes = optim.into_bytes().map_err(|e| ResumeError::Io {
        path: optim_path.display().to_string(),
        message: e.to_string(),
    })?;
    write_atomic(&optim_path, &bytes)?;
    write_atomic(
        &run.checkpoint_state(),
        serde_json::to_string_pretty(state)
            .expect("serialises")
            .as_bytes(),
    )?;
    Ok(())
}

fn save_resume_weights<M: Module>(net: &M, path: &Path) -> Result<(), ResumeError> {
    use burn::store::{BurnpackStore, ModuleSnapshot};
    let tmp = path.with_extension("partial");
    let mut store = BurnpackStore::from_file(&tmp).overwrite(true);
    net.save_into(&mut store).map_err(|e| ResumeError::Io {
        path: tmp.display().to_string(),
        message: e.to_string(),
    })?;
    std::fs::rename(&tmp, path).map_err(io_err(path))
}

/// Loads weights with their parameter ids from a run's `model.bpk`.
pub fn load_resume_weights<M: Module>(net: &mut M, path: &Path) -> Result<(), ResumeError> {
    use burn::store::{BurnpackStore, ModuleSnapshot};
    // Partial and unvalidated, so that what does not fit is named in one sentence.
    let mut store = BurnpackStore::from_file(path)
        .allow_partial(true)
        .validate(false);
    let r = net.load_from(&mut store).map_err(|e| ResumeError::Fit {
        path: path.display().to_string(),
        message: format!("cannot resume from it: {e}"),
    })?;
    if !r.missing.is_empty() || !r.errors.is_empty() {
        return Err(ResumeError::Fit {
            path: path.display().to_string(),
            message: format!(
                "does not fit the configured model: {}",
                misfit(&r).unwrap_or_default()
            ),
        });
    }
    Ok(())
}

/// What keeps a file's tensors from fitting a network, in one short sentence: the first
/// problem by tensor name (with both shapes where a shape differs) and, when there are more,
/// how many tensors do not fit in all; `None` when every tensor fits. (A whole report of a
/// wrong file runs to kilobytes.)
pub fn misfit(result: &ApplyResult) -> Option<String> {
    let first = match (
        result.errors.first(),
        result.missing.first(),
        result.unused.first(),
    ) {
        (
            Some(ApplyError::ShapeMismatch {
                path,
                expected,
                found,
            }),
            _,
            _,
        ) => {
            format!("tensor `{path}` is {found} in the file where the network wants {expected}")
        }
        (
            Some(ApplyError::DTypeMismatch {
                path,
                expected,
                found,
            }),
            _,
            _,
        ) => {
            format!("tensor `{path}` is {found:?} in the file where the network wants {expected:?}")
        }
        (
            Some(
                ApplyError::AdapterError { path, message }
                | ApplyError::LoadError { path, message },
            ),
            _,
            _,
        ) => format!("tensor `{path}`: {message}"),
        (None, Some((path, _)), _) => format!("tensor `{path}` is missing from the file"),
        (None, None, Some(path)) => {
            format!("tensor `{path}` of the file is not part of the network")
        }
        (None, None, None) => return None,
    };
    let (bad, missing, unused) = (
        result.errors.len(),
        result.missing.len(),
        result.unused.len(),
    );
    Some(if bad + missing + unused == 1 {
        first
    } else {
        format!(
            "{first}; {} tensors do not fit ({bad} of another shape or type, {missing} missing, \
             {unused} not part of the network)",
            bad + missing + unused
        )
    })
}
