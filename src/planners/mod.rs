//! Single-agent and fleet planners: A* from scratch, incremental D* Lite, and PIBT.
//!
//! The single-agent planners search any [`Passability`](crate::grid::Passability), so the
//! same code runs on the true map and on an agent's partial knowledge.

mod astar;
mod dstar;
mod escape;
pub mod lacam;
mod pibt;

pub use astar::{AStar, AStarResult};
pub use dstar::DStarLite;
pub(crate) use escape::{break_rotations, closes_cycle, Corridors, RefusedMoves, StallClock};
pub use pibt::{FollowRule, Pibt, STALL_STEPS};

/// Infinite cost in the planners' unit-cost arithmetic (far from `u32::MAX` so sums cannot wrap).
pub const INF: u32 = u32::MAX / 4;
