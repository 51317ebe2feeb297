//! A configuration value out of its range, as the section that owns the value reports it. The
//! section names the key within itself (`tick_ms`); `config` adds the section (`control.tick_ms`).

use std::fmt::Display;

/// A value refused by the section that owns it: the key, the value as written, and what to do.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("`{key}` = {value}: {reason}")]
pub struct Invalid {
    pub key: String,
    pub value: String,
    pub reason: String,
}

impl Invalid {
    pub fn new(key: &str, value: impl Display, reason: impl Into<String>) -> Invalid {
        Invalid { key: key.to_string(), value: value.to_string(), reason: reason.into() }
    }

    /// The same refusal with the key inside `section` (`control` + `tick_ms` → `control.tick_ms`).
    pub fn within(mut self, section: &str) -> Invalid {
        self.key = format!("{section}.{}", self.key);
        self
    }
}

/// `value` lies in `lo..=hi`, or `key` is refused saying so.
pub fn in_range<T: PartialOrd + Display>(key: &str, value: T, lo: T, hi: T) -> Result<(), Invalid> {
    if lo <= value && value <= hi {
        Ok(())
    } else {
        Err(Invalid::new(key, &value, format!("must be between {lo} and {hi}")))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_refusal_names_the_key_in_its_section_and_the_range() {
        let e = in_range("tick_ms", 0u32, 1, 100).unwrap_err().within("control");
        assert_eq!(e.to_string(), "`control.tick_ms` = 0: must be between 1 and 100");
        assert!(in_range("tick_ms", 100u32, 1, 100).is_ok());
        assert!(in_range("friction", f64::NAN, 0.05, 2.0).is_err(), "NaN is in no range");
    }
}
