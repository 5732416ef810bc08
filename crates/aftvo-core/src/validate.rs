//! Range checks for options and configuration fields: each failure is an
//! [`Error::InvalidOption`] that names the option and the valid range, so every command can say
//! what to change ("`model.n_heads`: expected an integer in 1..=64, got 0").

use crate::error::{Error, Result};

/// `value` is finite and in `[min, max]`.
pub fn in_range(name: &str, value: f64, min: f64, max: f64) -> Result<()> {
    if value.is_finite() && value >= min && value <= max {
        return Ok(());
    }
    Err(Error::invalid(
        name,
        format!("expected a number in [{min}, {max}], got {value}"),
    ))
}

/// `value` is finite, `> 0` and `≤ max`.
pub fn positive(name: &str, value: f64, max: f64) -> Result<()> {
    if value.is_finite() && value > 0.0 && value <= max {
        return Ok(());
    }
    Err(Error::invalid(
        name,
        format!("expected a number in (0, {max}], got {value}"),
    ))
}

/// `value` is finite and in `[min, max)` (probabilities, correlations).
pub fn below(name: &str, value: f64, min: f64, max: f64) -> Result<()> {
    if value.is_finite() && value >= min && value < max {
        return Ok(());
    }
    Err(Error::invalid(
        name,
        format!("expected a number in [{min}, {max}), got {value}"),
    ))
}

/// An integer in `min..=max`.
pub fn count(name: &str, value: usize, min: usize, max: usize) -> Result<()> {
    if (min..=max).contains(&value) {
        return Ok(());
    }
    Err(Error::invalid(
        name,
        format!("expected an integer in {min}..={max}, got {value}"),
    ))
}

/// Every value finite.
pub fn finite(name: &str, values: &[f64]) -> Result<()> {
    match values.iter().find(|v| !v.is_finite()) {
        None => Ok(()),
        Some(v) => Err(Error::invalid(
            name,
            format!("expected finite numbers, got {v}"),
        )),
    }
}

/// A name usable as a camera or sequence name: non-empty, no whitespace or control characters.
pub fn name(option: &str, value: &str) -> Result<()> {
    if !value.is_empty() && !value.chars().any(|c| c.is_whitespace() || c.is_control()) {
        return Ok(());
    }
    Err(Error::invalid(
        option,
        format!("expected a non-empty name without spaces, got {value:?}"),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranges_name_the_option_and_the_range() {
        assert!(in_range("x", 0.5, 0.0, 1.0).is_ok());
        let e = in_range("lr", f64::NAN, 0.0, 1.0).unwrap_err().to_string();
        assert_eq!(e, "lr: expected a number in [0, 1], got NaN");
        assert!(positive("w", 0.0, 10.0).is_err());
        assert!(positive("w", f64::INFINITY, f64::INFINITY).is_err());
        assert!(below("p", 1.0, 0.0, 1.0).is_err());
        assert!(below("p", 0.0, 0.0, 1.0).is_ok());
        let e = count("model.n_heads", 0, 1, 64).unwrap_err().to_string();
        assert_eq!(e, "model.n_heads: expected an integer in 1..=64, got 0");
        assert!(finite("v", &[1.0, f64::NAN]).is_err());
        assert!(name("--camera", "").is_err());
        assert!(name("--camera", "CAM A").is_err());
        assert!(name("--camera", "CAM_FRONT").is_ok());
    }
}
