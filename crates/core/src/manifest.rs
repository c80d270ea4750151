//! Model manifests: the `manifest.json` a shipped model carries beside its weights, so that
//! anyone can tell what made it: the fields of its kind (format, files, config), the
//! evaluation that scored the shipped files with the command that ran it, the commit it was
//! shipped at, and, when it came from a run directory, that run's metadata, checkpoint state
//! and config, with the recipe of its data. The three model kinds (perception, forecast,
//! policy) share this file's shape; what goes into `fields` is theirs.

use crate::run::{expand_home, git_commit};
use serde_json::Value;
use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum ManifestError {
    #[error("{path}: cannot read: {cause}")]
    Read { path: String, cause: std::io::Error },
    #[error("{path}: not JSON: {cause}")]
    Json {
        path: String,
        cause: serde_json::Error,
    },
    #[error("{path}: cannot write: {cause}")]
    Write { path: String, cause: std::io::Error },
}

/// Where a shipped model came from, beyond its own fields.
#[derive(Clone, Debug, Default)]
pub struct Provenance {
    /// The command line that scored and shipped it.
    pub command: String,
    /// The run directory it was trained in (a leading `~/` is the home directory): its
    /// run.json, checkpoint/state.json and config.toml go into the manifest.
    pub run: Option<PathBuf>,
    /// A text file with the exact commands that made its data, copied into the manifest.
    pub recipe: Option<PathBuf>,
}

fn read_text(path: &Path) -> Result<String, ManifestError> {
    std::fs::read_to_string(path).map_err(|cause| ManifestError::Read {
        path: path.display().to_string(),
        cause,
    })
}

/// A JSON file, read whole.
pub fn read_json(path: &Path) -> Result<Value, ManifestError> {
    serde_json::from_str(&read_text(path)?).map_err(|cause| ManifestError::Json {
        path: path.display().to_string(),
        cause,
    })
}

/// Writes `dir/manifest.json`: `fields`, then `evaluation` (with the command that ran it), the
/// commit it is shipped at, and what `provenance` names.
pub fn write(
    dir: &Path,
    mut fields: Value,
    evaluation: Value,
    provenance: &Provenance,
) -> Result<(), ManifestError> {
    fields["evaluation"] = evaluation;
    fields["evaluation"]["command"] = provenance.command.clone().into();
    fields["shipped_at_commit"] = git_commit().into();
    if let Some(run) = &provenance.run {
        let run = expand_home(run);
        fields["run"] = read_json(&run.join("run.json"))?;
        fields["checkpoint_state"] = read_json(&run.join("checkpoint").join("state.json"))?;
        fields["training_config"] = read_text(&run.join("config.toml"))?.into();
    }
    if let Some(recipe) = &provenance.recipe {
        fields["data_recipe"] = read_text(recipe)?.into();
    }
    let path = dir.join("manifest.json");
    let text = serde_json::to_string_pretty(&fields).expect("a JSON value serialises");
    std::fs::write(&path, text).map_err(|cause| ManifestError::Write {
        path: path.display().to_string(),
        cause,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_manifest_holds_the_fields_the_evaluation_and_what_the_run_directory_says() {
        let tmp = std::env::temp_dir().join(format!("wayguard-manifest-{}", std::process::id()));
        let run = tmp.join("run");
        std::fs::create_dir_all(run.join("checkpoint")).unwrap();
        std::fs::write(run.join("run.json"), r#"{"seed": 3}"#).unwrap();
        std::fs::write(run.join("checkpoint/state.json"), r#"{"step": 40}"#).unwrap();
        std::fs::write(run.join("config.toml"), "seed = 3\n").unwrap();
        std::fs::write(tmp.join("recipe.sh"), "make data\n").unwrap();
        let provenance = Provenance {
            command: "wayguard eval".into(),
            run: Some(run.clone()),
            recipe: Some(tmp.join("recipe.sh")),
        };
        let fields = serde_json::json!({ "format": "f-1" });
        write(
            &tmp,
            fields,
            serde_json::json!({ "miou": 0.5 }),
            &provenance,
        )
        .unwrap();
        let m = read_json(&tmp.join("manifest.json")).unwrap();
        assert_eq!(m["format"], "f-1");
        assert_eq!(m["evaluation"]["miou"], 0.5);
        assert_eq!(m["evaluation"]["command"], "wayguard eval");
        assert_eq!(m["run"]["seed"], 3);
        assert_eq!(m["checkpoint_state"]["step"], 40);
        assert_eq!(m["training_config"], "seed = 3\n");
        assert_eq!(m["data_recipe"], "make data\n");
        assert!(m["shipped_at_commit"].is_string());

        // A run directory without its checkpoint state is named in the error.
        std::fs::remove_file(run.join("checkpoint/state.json")).unwrap();
        let e = write(&tmp, serde_json::json!({}), Value::Null, &provenance).unwrap_err();
        assert!(e.to_string().contains("state.json"), "{e}");
        std::fs::remove_dir_all(&tmp).unwrap();
    }
}
