//! What a stored text may be. Every text field is NFC-normalised (so the same name typed on two
//! keyboards is one name), has a length cap and refuses control characters; a patient code must
//! also match the installation's pattern, since the schema keeps pseudonymous codes, never names.

use super::{Result, StoreError};
use crate::validate::Invalid;
use regex::Regex;
use serde::{Deserialize, Serialize};
use unicode_normalization::UnicodeNormalization;

/// Longest free text (notes).
pub const MAX_NOTES: usize = 2000;

/// `[store]`: what the records accept.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// The regular expression every patient code must match as a whole.
    pub patient_code_pattern: String,
}

impl Default for Config {
    fn default() -> Self {
        Config { patient_code_pattern: "[A-Za-z0-9-]+".into() }
    }
}

impl Config {
    /// The pattern, anchored at both ends.
    pub fn patient_codes(&self) -> std::result::Result<Regex, Invalid> {
        Regex::new(&format!("^(?:{})$", self.patient_code_pattern)).map_err(|e| {
            Invalid::new(
                "patient_code_pattern",
                format!("{:?}", self.patient_code_pattern),
                format!("is not a regular expression: {e}"),
            )
        })
    }

    pub fn validate(&self) -> std::result::Result<(), Invalid> {
        self.patient_codes().map(|_| ())
    }
}

fn invalid(field: &'static str, message: String) -> StoreError {
    StoreError::Invalid { field, message }
}

/// The normalised text, or why `field` refuses it. `lines`: newlines and tabs are allowed.
fn clean(field: &'static str, value: &str, max: usize, lines: bool) -> Result<String> {
    let v: String = value.trim().nfc().collect();
    if let Some(c) = v.chars().find(|c| c.is_control() && !(lines && (*c == '\n' || *c == '\t'))) {
        return Err(invalid(field, format!("must not contain control characters (found U+{:04X})", c as u32)));
    }
    if v.chars().count() > max {
        return Err(invalid(field, format!("must be at most {max} characters")));
    }
    Ok(v)
}

/// Characters that change how the text around them shows, or show as nothing: bidirectional
/// overrides, embeddings, isolates and marks, and zero-width characters. In a name they make
/// look-alikes ("cup" and "cu\u{200b}p", or a name that reads backwards).
fn invisible(c: char) -> bool {
    matches!(c, '\u{061C}' | '\u{200B}'..='\u{200F}' | '\u{202A}'..='\u{202E}' | '\u{2060}'..='\u{2064}'
        | '\u{2066}'..='\u{2069}' | '\u{FEFF}')
}

/// A name: one line, not empty, without invisible or direction-changing characters.
pub fn name(field: &'static str, value: &str, max: usize) -> Result<String> {
    let v = clean(field, value, max, false)?;
    if v.is_empty() {
        return Err(invalid(field, "must not be empty".into()));
    }
    if let Some(c) = v.chars().find(|c| invisible(*c)) {
        return Err(invalid(
            field,
            format!(
                "must not contain invisible or text-direction characters (found U+{:04X}): they make names that \
                 look alike but differ",
                c as u32
            ),
        ));
    }
    Ok(v)
}

/// Free text: may be empty, may have several lines.
pub fn notes(field: &'static str, value: &str) -> Result<String> {
    clean(field, value, MAX_NOTES, true)
}

/// A patient code: a name that matches `pattern`.
pub fn patient_code(value: &str, pattern: &Regex, written: &str) -> Result<String> {
    let v = name("code", value, 64)?;
    if !pattern.is_match(&v) {
        return Err(invalid(
            "code",
            format!(
                "must match the installation's pattern {written} (a pseudonymous code such as P-017, never a name)"
            ),
        ));
    }
    Ok(v)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn text_is_normalised_capped_and_free_of_control_characters() {
        assert_eq!(name("name", "  Tasse\u{0301} ", 100).unwrap(), "Tass\u{e9}", "NFC: e + combining acute is é");
        assert!(name("name", "   ", 100).is_err());
        assert!(name("name", "cup\u{0}", 100).is_err());
        assert!(name("name", "cup\nmug", 100).is_err(), "a name is one line");
        assert!(name("name", &"x".repeat(101), 100).is_err());
        for look_alike in ["cup\u{202e}gum", "cu\u{200b}p", "\u{2067}cup", "cup\u{feff}", "cup\u{200f}"] {
            let e = name("name", look_alike, 100).unwrap_err().to_string();
            assert!(e.contains("text-direction"), "{look_alike:?}: {e}");
        }
        assert_eq!(name("name", "Ümlaut-Tasse 2", 100).unwrap(), "Ümlaut-Tasse 2");
        assert_eq!(notes("notes", "tired\n\tthen better").unwrap(), "tired\n\tthen better");
        assert!(notes("notes", "bell\u{7}").is_err());
        assert!(notes("notes", "\u{202e}").is_ok(), "a format character is not a control character");
        assert!(notes("notes", &"n".repeat(MAX_NOTES + 1)).is_err());
    }

    #[test]
    fn a_patient_code_matches_the_whole_pattern() {
        let c = Config::default();
        let p = c.patient_codes().unwrap();
        assert_eq!(patient_code("P-017", &p, &c.patient_code_pattern).unwrap(), "P-017");
        for bad in ["Jane Doe", "Jane Doe\u{0}", "P_017", "p 1", ""] {
            let e = patient_code(bad, &p, &c.patient_code_pattern).unwrap_err().to_string();
            assert!(e.starts_with("code:"), "{bad:?}: {e}");
        }
        let strict = Config { patient_code_pattern: "P-[0-9]{3}".into() };
        let p = strict.patient_codes().unwrap();
        assert!(patient_code("P-017", &p, "").is_ok());
        assert!(patient_code("xP-017", &p, "").is_err(), "anchored");
        let broken = Config { patient_code_pattern: "P-(".into() };
        assert_eq!(broken.validate().unwrap_err().key, "patient_code_pattern");
    }
}
