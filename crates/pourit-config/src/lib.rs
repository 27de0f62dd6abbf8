//! pourit-config: what every owner of a robot.toml section shares (pourit-core's pipeline
//! sections, pourit-model's `[model]`, pourit-transport's `[zenoh]` and `[topics]`, pourit-viewer's
//! `[viewer]`, pourit-runtime's `[frame_loop]` and `[watchdog]`, pourit-ros2's `[ros2]`):
//!
//! * [`KeyError`]: a value out of its range, the one error type and message form for every
//!   section (`config key `<section>.<field>`: <rule>, got <value>`), the key as data;
//! * [`Section`]: a section's name in the file and its owner's checks, which pourit-shell's loader
//!   runs once for every section at load;
//! * [`Named`]: an enum a file or a flag names by words (`mode = "client"`, `--provider cuda`):
//!   the one text <-> value mapping, with [`UnknownName`] listing the words it knows.

use std::fmt::Display;

/// A robot.toml value out of its range: the dotted key (`section.field`, `section.field[i]`, or
/// a command-line flag that overrides it), the value as it was given, and the rule it breaks.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("config key `{key}`: {reason}{}", value.as_ref().map(|v| format!(", got {v}")).unwrap_or_default())]
pub struct KeyError {
    pub key: String,
    /// The offending value as written (`None` when the rule is about the key itself, or the value
    /// is already part of the reason).
    pub value: Option<String>,
    pub reason: String,
}

impl KeyError {
    /// `key` breaks `reason` (a reason that names the value itself, or needs none).
    pub fn new(key: impl Into<String>, reason: impl Into<String>) -> Self {
        Self { key: key.into(), value: None, reason: reason.into() }
    }

    /// `key`'s `value` breaks `rule` ("must be >= 1").
    pub fn value(key: impl Into<String>, value: impl Display, rule: impl Into<String>) -> Self {
        Self { key: key.into(), value: Some(value.to_string()), reason: rule.into() }
    }
}

/// A top-level section of robot.toml, owned by the crate that reads it.
pub trait Section {
    /// The section's name in the file (`[name]`).
    const NAME: &'static str;

    /// Checks every value's range; the error names the key. Checks that relate this section to
    /// another run where both are known (pourit-shell's loader). A section whose every value is
    /// checked while it is read (typed at load, a bad value a parse error naming its key) keeps
    /// this default.
    fn validate(&self) -> Result<(), KeyError> {
        Ok(())
    }
}

/// A word that names none of an enum's values: what was given and what would do.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("must be one of {}, got {got:?}", quoted(expected))]
pub struct UnknownName {
    pub got: String,
    pub expected: Vec<&'static str>,
}

fn quoted(names: &[&str]) -> String {
    names.iter().map(|n| format!("{n:?}")).collect::<Vec<_>>().join(", ")
}

/// An enum named by words in robot.toml or on the command line.
pub trait Named: Copy + PartialEq + Sized + 'static {
    /// Every value with its word, in the order messages list them.
    const NAMES: &'static [(&'static str, Self)];

    /// This value's word.
    fn name(self) -> &'static str {
        Self::NAMES.iter().find(|(_, v)| *v == self).map_or("", |(n, _)| n)
    }

    /// The value `text` names.
    fn from_name(text: &str) -> Result<Self, UnknownName> {
        Self::NAMES.iter().find(|(n, _)| *n == text).map(|(_, v)| *v).ok_or_else(|| UnknownName { got: text.to_string(), expected: Self::NAMES.iter().map(|(n, _)| *n).collect() })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, Clone, Copy, PartialEq)]
    enum Colour {
        Red,
        Dark,
    }

    impl Named for Colour {
        const NAMES: &'static [(&'static str, Self)] = &[("red", Colour::Red), ("dark_blue", Colour::Dark)];
    }

    #[test]
    fn names_both_ways_and_the_words_known() {
        assert_eq!((Colour::Red.name(), Colour::Dark.name()), ("red", "dark_blue"));
        assert_eq!(Colour::from_name("dark_blue"), Ok(Colour::Dark));
        let e = Colour::from_name("blue").unwrap_err();
        assert_eq!(e.to_string(), r#"must be one of "red", "dark_blue", got "blue""#);
    }

    #[test]
    fn one_message_form_with_and_without_the_value() {
        assert_eq!(KeyError::value("frame_loop.jobs", 0, "must be in 1..=64").to_string(), "config key `frame_loop.jobs`: must be in 1..=64, got 0");
        assert_eq!(KeyError::new("viewer.bind", "not a socket address").to_string(), "config key `viewer.bind`: not a socket address");
    }
}
