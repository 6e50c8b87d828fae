//! The one source of distance tables. Every user asks here:
//! - exact BFS tables ([`bfs`]) on any map: the true map's (the simulator's lower bound,
//!   full-information PIBT and LaCAM, LoRR's task check) and an agent's view (the swap
//!   technique);
//! - tables kept between steps ([`AgentTables`] per agent, [`GoalTables`] per goal, shared
//!   by the robots heading there and following the map's flips), bounded in memory;
//! - the contraflow variant ([`contraflow_distances`]), where a move also costs what an
//!   [`EdgeCosts`] charges (the hybrid's oncoming traffic), and its bounded table around an
//!   agent ([`ContraflowSearch::around`]), grown again when the agent walks out of it.
//!
//! D* Lite's cost to the goal is not a table: it is the planner's own search state, exact
//! on the cells between an agent and its goal, and it stays with the planner.

mod bfs;
mod cache;
mod contraflow;

pub use bfs::bfs;
pub use cache::{AgentTables, GoalTables, Table, MAX_CELLS};
pub use contraflow::{
    contraflow_distances, Around, ContraflowSearch, EdgeCosts, FLOW_SCALE, MAX_EXTRA_STEPS,
};
