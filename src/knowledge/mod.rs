//! What the agents know of the map: per-agent grid memory, the shared exploration map
//! built from small deltas, and the three knowledge modes of the paper's ablation.
//!
//! Each agent's newly observed cells form a delta `(cell, blocked)`. Deltas are fused into
//! a versioned [`SharedMap`] with a log; every agent consumes the log since its own cursor
//! (hearing only teammates within the communication range, when one is set), and the cells
//! whose passability flipped in its view are exactly what its D* Lite repairs.

mod fleet_knowledge;
mod flips;
mod shared;
mod sharing;
mod view;

pub use fleet_knowledge::{log_limit, FleetKnowledge, LOG_TAIL};
pub use shared::{Batch, Delta, SharedMap};
pub use sharing::{KnowledgeError, KnowledgeMode, ShareConfig, Traffic, DELTA_BYTES};
pub use view::{CellState, Knowledge, Learned, NOT_SENSED};
