//! The plumbing every stage's TOML configuration shares: a user file merged over the built-in
//! defaults, and value checks that name the field they reject, so an error reads
//! `my.toml: field `thresholds.static_block`: must lie in [0, 1], got 1.5`.

/// A rejected field and why.
pub type FieldError = (String, String);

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
