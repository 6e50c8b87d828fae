//! Single-agent and fleet planners: A* from scratch, incremental D* Lite, the one PIBT
//! (with its full-information planner), and LaCAM on top of it.
//!
//! The single-agent planners search any [`Passability`](crate::grid::Passability), so the
//! same code runs on the true map and on an agent's partial knowledge.

mod astar;
mod cost;
mod dstar;
pub mod lacam;
mod pibt;
pub mod station;

pub use astar::{AStar, AStarResult};
pub use cost::INF;
pub use dstar::DStarLite;
pub(crate) use pibt::{break_cycles, Corridors};
pub use pibt::{FollowRule, Options, Pibt, PriorityInheritance, Rules, View, STALL_STEPS};
