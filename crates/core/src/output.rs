//! Output paths, checked before the work that fills them: a command that runs for minutes or
//! hours must not end in "cannot write" and lose what it computed. Every command that writes
//! where the user says checks each such path first, with [`file`], [`png_file`] or [`dir`].

use std::path::Path;

#[derive(Debug, thiserror::Error)]
pub enum OutputError {
    #[error("{path}: is a directory, not a file; give a file name")]
    IsDirectory { path: String },
    #[error("{path}: is a file, not a directory")]
    IsFile { path: String },
    #[error("{path}: cannot be created: {blocker} is a file, not a directory")]
    Blocked { path: String, blocker: String },
    #[error("{path}: cannot create the directory: {message}")]
    Create { path: String, message: String },
    #[error("{path}: the output is a PNG image; give it a .png name")]
    NotPng { path: String },
    #[error("{path}: cannot write: {message}")]
    Write { path: String, message: String },
}

/// Checks that `path` can be written as a file: it is not a directory, and the directory it
/// goes in exists or is made here (the surest test that it can be made).
pub fn file(path: &Path) -> Result<(), OutputError> {
    if path.is_dir() {
        return Err(OutputError::IsDirectory {
            path: path.display().to_string(),
        });
    }
    match path.parent() {
        Some(parent) if !parent.as_os_str().is_empty() => make_dir(parent, path),
        // A bare file name goes in the working directory.
        _ => Ok(()),
    }
}

/// [`file`] for a PNG writer: the name must end in `.png` (any case), since a reader goes by
/// the extension and a `.jpg` holding PNG bytes fails or misleads it.
pub fn png_file(path: &Path) -> Result<(), OutputError> {
    if !path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("png"))
    {
        return Err(OutputError::NotPng {
            path: path.display().to_string(),
        });
    }
    file(path)
}

/// Makes `path` a directory with its parents, or checks that it is one.
pub fn dir(path: &Path) -> Result<(), OutputError> {
    if path.exists() && !path.is_dir() {
        return Err(OutputError::IsFile {
            path: path.display().to_string(),
        });
    }
    make_dir(path, path)
}

/// Makes `dir` with its parents; errors are about `output`, the path asked for.
fn make_dir(dir: &Path, output: &Path) -> Result<(), OutputError> {
    let shown = output.display().to_string();
    std::fs::create_dir_all(dir).map_err(|e| {
        // The OS says only "File exists" or "Not a directory": name the file in the way.
        match dir.ancestors().find(|a| a.is_file()) {
            Some(blocker) => OutputError::Blocked {
                path: shown.clone(),
                blocker: blocker.display().to_string(),
            },
            None => OutputError::Create {
                path: shown.clone(),
                message: e.to_string(),
            },
        }
    })
}

/// Writes through a `.partial` file and a rename, so a reader (or a resume after a crash)
/// finds the old file or the new one, never half of one. Missing parent directories are made;
/// errors name `path`, the file asked for, and a failed write leaves no temporary behind.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), OutputError> {
    if let Some(parent) = path.parent()
        && !parent.as_os_str().is_empty()
    {
        dir(parent)?;
    }
    let tmp = path.with_extension("partial");
    let written = std::fs::write(&tmp, bytes).and_then(|()| std::fs::rename(&tmp, path));
    written.map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        OutputError::Write {
            path: path.display().to_string(),
            message: e.to_string(),
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn temp(name: &str) -> std::path::PathBuf {
        let d = std::env::temp_dir().join(format!("wayguard-output-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn a_file_in_the_way_is_named_and_nothing_is_written() {
        let root = temp("blocked");
        let plain = root.join("plain");
        std::fs::write(&plain, "x").unwrap();
        let e = file(&plain.join("a.jsonl")).unwrap_err().to_string();
        assert!(e.contains("plain is a file, not a directory"), "{e}");
        let e = dir(&plain.join("deeper/run")).unwrap_err().to_string();
        assert!(e.contains("plain is a file"), "{e}");
        let e = dir(&plain).unwrap_err().to_string();
        assert!(e.ends_with("plain: is a file, not a directory"), "{e}");
        let e = file(&root).unwrap_err().to_string();
        assert!(e.contains("is a directory, not a file"), "{e}");
        assert_eq!(std::fs::read_to_string(&plain).unwrap(), "x");
        let _ = std::fs::remove_dir_all(&root);
    }

    #[test]
    fn missing_parents_are_made_and_png_names_are_required() {
        let root = temp("made");
        let out = root.join("a/b/map.png");
        png_file(&out).unwrap();
        assert!(root.join("a/b").is_dir() && !out.exists());
        let e = png_file(&root.join("map.jpg")).unwrap_err().to_string();
        assert!(e.contains("map.jpg") && e.contains(".png name"), "{e}");
        assert!(png_file(&root.join("MAP.PNG")).is_ok());
        assert!(file(Path::new("bare-name.json")).is_ok());
        let _ = std::fs::remove_dir_all(&root);
    }

    #[test]
    fn an_atomic_write_that_fails_names_the_file_and_leaves_no_temporary() {
        let root = temp("atomic");
        let target = root.join("state.json");
        write_atomic(&target, b"1").unwrap();
        assert_eq!(std::fs::read(&target).unwrap(), b"1");
        // A directory where the file should go: the rename fails.
        let blocked = root.join("taken");
        std::fs::create_dir_all(blocked.join("inside")).unwrap();
        let e = write_atomic(&blocked, b"2").unwrap_err().to_string();
        assert!(
            e.starts_with(&format!("{}: cannot write", blocked.display())),
            "{e}"
        );
        assert!(!e.contains(".partial"), "{e}");
        assert!(!root.join("taken.partial").exists());
        let _ = std::fs::remove_dir_all(&root);
    }
}
