//! How a fleet shares what it sees: the knowledge modes of the paper's ablation, the
//! share rounds' period and range, the communication counters, and the set-ups that
//! cannot work.

use serde::{Deserialize, Serialize};

/// Bytes one delta costs on the wire: a 4-byte cell index and a 1-byte state.
pub const DELTA_BYTES: u64 = 5;

/// A knowledge set-up that cannot work.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum KnowledgeError {
    #[error("share period must be at least 1")]
    ZeroSharePeriod,
    /// `full` mode plans on the true map, which was not given.
    #[error("full knowledge mode needs the map")]
    FullNeedsMap,
}

/// Where an agent's planning knowledge comes from (the paper's ablation).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "lowercase")]
pub enum KnowledgeMode {
    /// The true map is known from the start.
    Full,
    /// Own observations plus teammates' deltas through the shared map.
    #[default]
    Shared,
    /// Own observations only.
    Local,
}

/// How knowledge is shared.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct ShareConfig {
    pub mode: KnowledgeMode,
    /// Deltas are exchanged every `period` steps (1 = every step).
    pub period: u32,
    /// Agents hear only teammates within this Chebyshev distance (`None` = everyone).
    pub range: Option<u32>,
}

impl Default for ShareConfig {
    fn default() -> Self {
        ShareConfig {
            mode: KnowledgeMode::Shared,
            period: 1,
            range: None,
        }
    }
}

/// Communication counters of one episode or session.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Traffic {
    /// Deltas sent by agents (each sent once, by broadcast).
    pub cells_sent: u64,
    /// `cells_sent * DELTA_BYTES`.
    pub bytes_sent: u64,
    /// Deltas received and applied by teammates.
    pub cells_delivered: u64,
    /// What sending every agent the whole map (2 bits a cell) at every share round would cost.
    pub full_sync_bytes: u64,
    pub share_rounds: u64,
}
