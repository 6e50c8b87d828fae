//! The learned policy's input, written once and used both to write training data and to
//! serve, so that the two can never disagree.
//!
//! Per agent: `[3, W, W]` channels centred on the agent (W odd, default 15 as EPOM):
//! - 0, obstacles: from the agent's grid memory (what it has seen itself, EPOM's input) or
//!   from its planning view (shared map), configurable; cells outside the map read as 1,
//!   unknown cells as 0;
//! - 1, agents: the sensed `(2R+1)^2` agents window pasted at the centre (the agent itself
//!   included), zero beyond the sensor's radius;
//! - 2, goal: a single 1 at the agent's goal, projected onto the border when outside.
//!
//! Plus 4 scalars `[x, y, tx, ty]`: the agent's and its goal's `(row, col)` offsets from its
//! start cell, each `v / max(|v|, 64)` (EPOM's normalisation).

use crate::grid::{Cell, Dims};
use crate::knowledge::{CellState, FleetKnowledge, Knowledge};
use crate::sim::{goal_in_window, FleetObs};
use serde::{Deserialize, Serialize};

/// Number of scalar inputs.
pub const SCALARS: usize = 4;
/// Number of channels.
pub const CHANNELS: usize = 3;

/// Which knowledge the obstacle channel reads.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "lowercase")]
pub enum ObstacleSource {
    /// The agent's own grid memory.
    #[default]
    Memory,
    /// The knowledge the agent plans on (the shared map in `shared` mode).
    View,
}

/// A window side the encoding cannot have.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
#[error("window must be odd and in 3..=63, got {0}")]
pub struct BadWindow(pub usize);

/// Encoding settings; the model's input shape follows from `window`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct EncodeConfig {
    pub window: usize,
    pub obstacles: ObstacleSource,
}

impl Default for EncodeConfig {
    fn default() -> Self {
        EncodeConfig {
            window: 15,
            obstacles: ObstacleSource::Memory,
        }
    }
}

impl EncodeConfig {
    /// Checks the window size.
    pub fn validate(&self) -> Result<(), BadWindow> {
        if self.window % 2 == 0 || self.window < 3 || self.window > 63 {
            return Err(BadWindow(self.window));
        }
        Ok(())
    }
    /// Bytes of one agent's channels.
    pub fn obs_len(&self) -> usize {
        CHANNELS * self.window * self.window
    }
}

/// Everything the encoder needs about one agent.
pub struct AgentView<'a> {
    pub knowledge: &'a Knowledge,
    pub pos: Cell,
    pub start: Cell,
    pub goal: Cell,
    /// The sensed agents window (`(2R+1)^2`, row-major) and its radius `R`.
    pub agents_window: &'a [u8],
    pub sensor_radius: u32,
}

/// Encodes agent `i` of a fleet observation, reading the obstacle channel from the source
/// `cfg` names. The one entry point for both the training data and the served policy, so
/// the two build the agent's view the same way.
pub fn encode_agent(
    cfg: &EncodeConfig,
    knowledge: &FleetKnowledge,
    obs: &FleetObs,
    i: usize,
    start: Cell,
    out: &mut [u8],
    scalars: &mut [f32; SCALARS],
) {
    let k = match cfg.obstacles {
        ObstacleSource::Memory => knowledge.memory(i),
        ObstacleSource::View => knowledge.view(i),
    };
    let view = AgentView {
        knowledge: k,
        pos: obs.positions[i],
        start,
        goal: obs.goals[i],
        agents_window: obs.agent_window(i),
        sensor_radius: obs.radius,
    };
    encode(cfg, k.dims(), &view, out, scalars);
}

/// EPOM's coordinate normalisation.
pub fn normalise(v: i64) -> f32 {
    v as f32 / (v.unsigned_abs() as f32).max(64.0)
}

/// Writes one agent's channels into `obs` (`3 * W * W` bytes, 0/1) and its scalars.
pub fn encode(
    cfg: &EncodeConfig,
    dims: Dims,
    a: &AgentView,
    obs: &mut [u8],
    scalars: &mut [f32; SCALARS],
) {
    let w = cfg.window;
    let h = (w / 2) as i64;
    debug_assert_eq!(obs.len(), cfg.obs_len());
    obs.iter_mut().for_each(|b| *b = 0);
    let (obst, rest) = obs.split_at_mut(w * w);
    let (agents, goal) = rest.split_at_mut(w * w);
    for dr in -h..=h {
        for dc in -h..=h {
            let (r, c) = (a.pos.row as i64 + dr, a.pos.col as i64 + dc);
            let k = ((dr + h) as usize) * w + (dc + h) as usize;
            let outside = r < 0 || c < 0 || r >= dims.height as i64 || c >= dims.width as i64;
            obst[k] = u8::from(
                outside
                    || a.knowledge.state(dims.idx(Cell::new(r as u32, c as u32)))
                        == CellState::Blocked,
            );
        }
    }
    let sr = a.sensor_radius as i64;
    let side = (2 * sr + 1) as usize;
    for dr in -sr.min(h)..=sr.min(h) {
        for dc in -sr.min(h)..=sr.min(h) {
            let src = ((dr + sr) as usize) * side + (dc + sr) as usize;
            agents[((dr + h) as usize) * w + (dc + h) as usize] = a.agents_window[src];
        }
    }
    let (gr, gc) = goal_in_window(a.pos, a.goal, h as u32);
    goal[gr * w + gc] = 1;
    let off = |x: u32, o: u32| x as i64 - o as i64;
    *scalars = [
        normalise(off(a.pos.row, a.start.row)),
        normalise(off(a.pos.col, a.start.col)),
        normalise(off(a.goal.row, a.start.row)),
        normalise(off(a.goal.col, a.start.col)),
    ];
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grid::Dims;

    #[test]
    fn layout_on_a_hand_built_case() {
        // 4x5 map; the agent at (1, 1) knows a wall at (0, 2); window 5 (h = 2).
        let dims = Dims {
            width: 5,
            height: 4,
        };
        let mut k = Knowledge::unknown(dims);
        k.learn(dims.idx(Cell::new(0, 2)), true);
        k.learn(dims.idx(Cell::new(2, 2)), false);
        // Sensor radius 1: another agent at (2, 2) (bottom-right of the 3x3 window).
        let agents_window = [0, 0, 0, 0, 1, 0, 0, 0, 1];
        let cfg = EncodeConfig {
            window: 5,
            obstacles: ObstacleSource::Memory,
        };
        let mut obs = vec![9u8; cfg.obs_len()];
        let mut sc = [0f32; 4];
        let view = AgentView {
            knowledge: &k,
            pos: Cell::new(1, 1),
            start: Cell::new(3, 0),
            goal: Cell::new(3, 4),
            agents_window: &agents_window,
            sensor_radius: 1,
        };
        encode(&cfg, dims, &view, &mut obs, &mut sc);
        #[rustfmt::skip]
        let obstacles = [
            1, 1, 1, 1, 1, // row -1: outside the map
            1, 0, 0, 1, 0, // row 0: col -1 outside, wall at (0, 2)
            1, 0, 0, 0, 0,
            1, 0, 0, 0, 0,
            1, 0, 0, 0, 0, // row 3: the last map row
        ];
        assert_eq!(&obs[..25], &obstacles);
        #[rustfmt::skip]
        let agents = [
            0, 0, 0, 0, 0,
            0, 0, 0, 0, 0,
            0, 0, 1, 0, 0,
            0, 0, 0, 1, 0,
            0, 0, 0, 0, 0,
        ];
        assert_eq!(&obs[25..50], &agents);
        // Goal (3, 4) is 2 rows down, 3 cols right: clipped to (2, 2) -> window (4, 4).
        let mut goal = [0u8; 25];
        goal[24] = 1;
        assert_eq!(&obs[50..], &goal);
        assert_eq!(sc, [-2.0 / 64.0, 1.0 / 64.0, 0.0, 4.0 / 64.0]);
    }

    #[test]
    fn normalisation_saturates() {
        assert_eq!(normalise(32), 0.5);
        assert_eq!(normalise(-64), -1.0);
        assert_eq!(normalise(200), 1.0);
        assert_eq!(normalise(0), 0.0);
    }
}
