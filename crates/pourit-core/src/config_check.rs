//! Checks of single robot.toml values: each failure is a [`KeyError`] naming the dotted key
//! (`section.field`), the value and the rule. Used by every section's [`pourit_config::Section::validate`]
//! in this crate (a `KeyError` becomes [`crate::Error::Key`] through `?`).

use pourit_config::KeyError;

pub(crate) fn bad(key: &str, reason: impl Into<String>) -> KeyError {
    KeyError::new(key, reason)
}

pub(crate) fn finite(key: &str, v: f64) -> Result<f64, KeyError> {
    if v.is_finite() {
        Ok(v)
    } else {
        Err(bad(key, format!("must be a finite number, got {v}")))
    }
}

pub(crate) fn positive(key: &str, v: f64) -> Result<(), KeyError> {
    if finite(key, v)? > 0.0 {
        Ok(())
    } else {
        Err(bad(key, format!("must be > 0, got {v}")))
    }
}

pub(crate) fn non_negative(key: &str, v: f64) -> Result<(), KeyError> {
    if finite(key, v)? >= 0.0 {
        Ok(())
    } else {
        Err(bad(key, format!("must be >= 0, got {v}")))
    }
}

pub(crate) fn in_open_unit(key: &str, v: f64) -> Result<(), KeyError> {
    if finite(key, v)? > 0.0 && v < 1.0 {
        Ok(())
    } else {
        Err(bad(key, format!("must be in (0, 1), got {v}")))
    }
}
