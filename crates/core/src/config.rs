//! The plumbing every stage's TOML configuration shares: a user file merged over the built-in
//! defaults, and value checks that name the field they reject, so an error reads
//! `my.toml: field `thresholds.static_block`: must lie in [0, 1], got 1.5`.

use std::path::Path;

/// A rejected field and why.
pub type FieldError = (String, String);

/// A configuration that cannot be read, parsed or accepted. Every message names where the
/// text came from (a file, a built-in preset, "overrides") and, where one is at fault, the
/// field.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    // The OS error is in the message, not a `source`, which would print it twice in a chain.
    #[error("cannot read {what} {path}: {cause}")]
    Io {
        what: &'static str,
        path: String,
        cause: std::io::Error,
    },
    #[error("{origin}: TOML syntax error: {message}")]
    Syntax { origin: String, message: String },
    #[error("{origin}: field `{field}`: {message}")]
    Field {
        origin: String,
        field: String,
        message: String,
    },
}

impl ConfigError {
    /// The error of a rejected field of the text from `origin`.
    pub fn field(origin: &str, (field, message): FieldError) -> Self {
        Self::Field {
            origin: origin.to_owned(),
            field,
            message,
        }
    }
}

/// Reads the config file at `path` (a `what`, e.g. "shield config", for the error); returns
/// its origin (the path as the user wrote it) and its text.
pub fn read(path: &Path, what: &'static str) -> Result<(String, String), ConfigError> {
    let origin = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|cause| ConfigError::Io {
        what,
        path: origin.clone(),
        cause,
    })?;
    Ok((origin, text))
}

/// Parses TOML text from `origin` into a table, for merging.
pub fn parse_table(text: &str, origin: &str) -> Result<toml::Table, ConfigError> {
    text.parse::<toml::Table>()
        .map_err(|e| ConfigError::Syntax {
            origin: origin.to_owned(),
            message: e.to_string(),
        })
}

/// The config a merged table describes, checked by `validate`; a wrong or missing field is
/// named by its dotted path, as from `origin`.
pub fn from_table<T: serde::de::DeserializeOwned>(
    table: toml::Table,
    origin: &str,
    validate: impl FnOnce(&T) -> Result<(), FieldError>,
) -> Result<T, ConfigError> {
    let config: T = serde_path_to_error::deserialize(toml::Value::Table(table)).map_err(|e| {
        ConfigError::Field {
            origin: origin.to_owned(),
            field: e.path().to_string(),
            message: e.into_inner().to_string(),
        }
    })?;
    validate(&config).map_err(|e| ConfigError::field(origin, e))?;
    Ok(config)
}

/// Reads a whole config from TOML text into `T`; the error names the field by its dotted path
/// and says what is wrong with it, e.g. "field `optim.batch_size` is missing" or "field
/// `optim.lr` (line 12): invalid type: string \"fast\", expected f64". (serde names a missing
/// key only by the table that lacks it, `.` at the top, and the TOML error's excerpt would
/// show that table's first line instead of the field.)
pub fn deserialize<T: serde::de::DeserializeOwned>(text: &str) -> Result<T, String> {
    let de = toml::Deserializer::parse(text).map_err(|e| format!("TOML syntax error: {e}"))?;
    serde_path_to_error::deserialize(de).map_err(|e| {
        let table = e.path().to_string();
        let inner = e.inner();
        let message = inner.message();
        let missing = message
            .strip_prefix("missing field `")
            .and_then(|rest| rest.strip_suffix('`'));
        match missing {
            Some(key) if table == "." => format!("field `{key}` is missing"),
            Some(key) => format!("field `{table}.{key}` is missing"),
            None => {
                let line = inner
                    .span()
                    .map(|span| text[..span.start.min(text.len())].matches('\n').count() + 1);
                match line {
                    Some(line) => format!("field `{table}` (line {line}): {message}"),
                    None => format!("field `{table}`: {message}"),
                }
            }
        }
    })
}

/// Recursively overwrites `base` with `over`; tables merge, everything else replaces.
pub fn merge(base: &mut toml::Table, over: &toml::Table) {
    for (key, value) in over {
        match (base.get_mut(key), value) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge(b, o),
            _ => {
                base.insert(key.clone(), value.clone());
            }
        }
    }
}

pub fn check(ok: bool, field: &str, message: impl FnOnce() -> String) -> Result<(), FieldError> {
    if ok {
        Ok(())
    } else {
        Err((field.to_owned(), message()))
    }
}

pub fn positive(v: f64, field: &str) -> Result<(), FieldError> {
    check(v.is_finite() && v > 0.0, field, || {
        format!("must be > 0, got {v}")
    })
}

pub fn non_negative(v: f64, field: &str) -> Result<(), FieldError> {
    check(v.is_finite() && v >= 0.0, field, || {
        format!("must be >= 0, got {v}")
    })
}

/// A probability or fraction.
pub fn unit_interval(v: f64, field: &str) -> Result<(), FieldError> {
    check((0.0..=1.0).contains(&v), field, || {
        format!("must lie in [0, 1], got {v}")
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tables_merge_and_values_replace() {
        let mut base: toml::Table = "a = 1\n[t]\nx = 1\ny = 2\n".parse().unwrap();
        let over: toml::Table = "a = 3\n[t]\ny = 5\n".parse().unwrap();
        merge(&mut base, &over);
        assert_eq!(base.to_string(), "a = 3\n\n[t]\nx = 1\ny = 5\n");
    }

    #[derive(Debug, serde::Deserialize)]
    struct Config {
        seed: u64,
        optim: Optim,
    }

    #[derive(Debug, serde::Deserialize)]
    struct Optim {
        steps: u64,
        lr: f64,
    }

    #[test]
    fn typed_configs_name_the_missing_or_bad_field_by_its_path() {
        let e = deserialize::<Config>("[optim]\nsteps = 3\nlr = 0.1\n").unwrap_err();
        assert_eq!(e, "field `seed` is missing");
        let e = deserialize::<Config>("seed = 1\n[optim]\nsteps = 3\n").unwrap_err();
        assert_eq!(e, "field `optim.lr` is missing");
        let e = deserialize::<Config>("seed = 1\n[optim]\nsteps = 3\nlr = \"x\"\n").unwrap_err();
        assert!(
            e.starts_with("field `optim.lr` (line 4): invalid type"),
            "{e}"
        );
        let e = deserialize::<Config>("seed = \n").unwrap_err();
        assert!(e.starts_with("TOML syntax error"), "{e}");
        let ok = deserialize::<Config>("seed = 1\n[optim]\nsteps = 3\nlr = 0.1\n").unwrap();
        assert_eq!((ok.seed, ok.optim.steps, ok.optim.lr), (1, 3, 0.1));
    }

    #[test]
    fn checks_name_the_field() {
        assert_eq!(
            unit_interval(1.5, "t.p"),
            Err(("t.p".to_owned(), "must lie in [0, 1], got 1.5".to_owned()))
        );
        assert!(positive(0.0, "t.q").is_err() && positive(f64::NAN, "t.q").is_err());
        assert!(non_negative(0.0, "t.r").is_ok() && non_negative(-1.0, "t.r").is_err());
    }
}
