//! Map sources: MovingAI `.map` / `.scen` files, a plain ASCII format, and generators
//! (random, maze, warehouse, LoRR-style warehouses with stations), POGEMA's map strings
//! with their start and target pools, plus the placement of agents that makes an instance.
//!
//! Every parser reports errors as [`MapError`], which names the line (1-based) and what
//! is wrong with it, so that a user who brings a broken file can fix it; generators and
//! agent placement report theirs the same way, without a line.

mod ascii;
mod generate;
mod instance;
mod lorr;
mod movingai;
mod pogema;

pub use ascii::{parse_ascii, to_ascii};
pub use generate::{maze, random_grid, warehouse, warehouse_fitting, MapSpec, WarehouseSpec};
pub use instance::{place_agents, Instance};
pub use lorr::{lorr_warehouse, Floor, LorrSpec};
pub use movingai::{parse_map, parse_scen, write_map, write_scen, ScenEntry};
pub use pogema::{looks_like_pogema, parse_pogema, PogemaMap};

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

/// Reads a map from text, guessing the format: MovingAI when it starts with `type`, a
/// POGEMA grid string when it uses `!` or `$` (its pools dropped: see [`parse_pogema`]),
/// plain ASCII otherwise.
pub fn parse_any(text: &str) -> Result<crate::grid::Grid, MapError> {
    if text.trim_start().starts_with("type") {
        parse_map(text)
    } else if looks_like_pogema(text) {
        parse_pogema(text).map(|m| m.grid)
    } else {
        parse_ascii(text)
    }
}
