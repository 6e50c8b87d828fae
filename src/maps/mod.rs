//! Map sources: MovingAI `.map` / `.scen` files, a plain ASCII format, and generators
//! (random, maze, warehouse, LoRR-style warehouses with stations), POGEMA's map strings
//! with their start and target pools, plus the placement of agents that makes an instance.
//!
//! Every parser reports errors as [`MapError`], which names the line (1-based) and what
//! is wrong with it, so that a user who brings a broken file can fix it; generators and
//! agent placement report theirs the same way, without a line.

mod ascii;
mod error;
mod generate;
mod instance;
mod lorr;
mod lorr_instance;
mod movingai;
mod pogema;

pub use ascii::{parse_ascii, to_ascii};
pub use error::MapError;
pub use generate::{
    maze, random_grid, warehouse, warehouse_fitting, MapSpec, WarehouseSpec, MAX_SIDE,
};
pub use instance::{place_agents, Instance};
pub use lorr::{lorr_warehouse, Floor, LorrSpec};
#[cfg(test)]
pub(crate) use lorr_instance::fixture::lorr_fixture;
pub use lorr_instance::{read_lorr_instance, LorrAssignment, LorrError, LorrInstance};
pub use movingai::{map_header_dims, parse_map, parse_scen, write_map, write_scen, ScenEntry};
pub use pogema::{looks_like_pogema, parse_pogema, PogemaMap};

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
