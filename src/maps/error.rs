//! What a malformed map, scenario or generator setting reports: the line and what is
//! wrong there.

use std::fmt;

/// A malformed map or scenario: the 1-based line and what is wrong there.
///
/// `line` is 0 for problems that concern the whole file (for example "no rows").
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MapError {
    pub line: usize,
    pub message: String,
}

impl MapError {
    pub fn new(line: usize, message: impl Into<String>) -> Self {
        MapError {
            line,
            message: message.into(),
        }
    }

    /// A problem of the whole map or instance (a generator's settings, agent placement).
    pub fn whole(message: impl Into<String>) -> Self {
        Self::new(0, message)
    }
}

impl fmt::Display for MapError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.line == 0 {
            write!(f, "{}", self.message)
        } else {
            write!(f, "line {}: {}", self.line, self.message)
        }
    }
}

impl std::error::Error for MapError {}
