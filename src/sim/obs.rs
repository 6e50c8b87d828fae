//! What the agents sense: POGEMA's local windows.

use crate::grid::{Cell, Dims, Grid};

/// One step's observations of a whole fleet, as the agents' sensors deliver them.
///
/// Each agent sees the `(2R+1)^2` window centred on itself: obstacles (cells outside the
/// map read as obstacles) and active agents (itself at the centre). It also knows its own
/// goal; other agents' goals are never part of an observation.
#[derive(Clone, Debug, Default)]
pub struct FleetObs {
    pub radius: u32,
    /// The step about to be planned (0 before the first move).
    pub step: u32,
    pub dims: Option<Dims>,
    pub positions: Vec<Cell>,
    pub goals: Vec<Cell>,
    pub active: Vec<bool>,
    /// `n * side * side` bytes, row-major per agent, 1 = blocked or outside the map.
    pub obstacles: Vec<u8>,
    /// `n * side * side` bytes, 1 = an active agent stands there.
    pub agents: Vec<u8>,
    /// Active agents that stand still this step whatever is planned: a robot its
    /// controller holds (paused, charging), or one that arrived and stays on the floor.
    /// Planners treat them as obstacles nobody can push; empty means none (the simulator
    /// holds nobody).
    pub held: Vec<bool>,
    /// Where each robot faces, for robots that turn ([`crate::motion::Motion::Rotate`]):
    /// planners then rank moves along the heading first. Empty under grid motion.
    pub headings: Vec<crate::motion::Heading>,
}

impl FleetObs {
    pub fn side(&self) -> usize {
        2 * self.radius as usize + 1
    }
    pub fn len(&self) -> usize {
        self.positions.len()
    }
    pub fn is_empty(&self) -> bool {
        self.positions.is_empty()
    }
    /// Whether agent `i` is held this step (see [`FleetObs::held`]).
    pub fn is_held(&self, i: usize) -> bool {
        self.held.get(i).copied().unwrap_or(false)
    }
    /// Agent `i`'s obstacle window.
    pub fn obstacle_window(&self, i: usize) -> &[u8] {
        let s = self.side() * self.side();
        &self.obstacles[i * s..(i + 1) * s]
    }
    /// Agent `i`'s agents window.
    pub fn agent_window(&self, i: usize) -> &[u8] {
        let s = self.side() * self.side();
        &self.agents[i * s..(i + 1) * s]
    }
    /// Whether agent `i` sees an agent at map cell `c` (false outside its window).
    pub fn sees_agent_at(&self, i: usize, c: Cell) -> bool {
        match window_offset(self.positions[i], c, self.radius) {
            Some(k) => self.agent_window(i)[k] != 0,
            None => false,
        }
    }
    /// The goal channel: agent `i`'s goal as `(row, col)` inside its window, projected onto
    /// the border when the goal lies outside (POGEMA's clipping).
    pub fn goal_in_window(&self, i: usize) -> (usize, usize) {
        goal_in_window(self.positions[i], self.goals[i], self.radius)
    }
}

/// Index inside the window of agent at `center` for map cell `c`, if `c` is within radius.
pub fn window_offset(center: Cell, c: Cell, radius: u32) -> Option<usize> {
    let dr = c.row as i64 - center.row as i64 + radius as i64;
    let dc = c.col as i64 - center.col as i64 + radius as i64;
    let side = 2 * radius as i64 + 1;
    ((0..side).contains(&dr) && (0..side).contains(&dc)).then(|| (dr * side + dc) as usize)
}

/// The goal's place in the window, clipped to the border.
pub fn goal_in_window(center: Cell, goal: Cell, radius: u32) -> (usize, usize) {
    let r = radius as i64;
    let dr = (goal.row as i64 - center.row as i64).clamp(-r, r) + r;
    let dc = (goal.col as i64 - center.col as i64).clamp(-r, r) + r;
    (dr as usize, dc as usize)
}

/// Writes agent-centred obstacle windows for `positions` into `out` (cleared first).
pub fn obstacle_windows(grid: &Grid, positions: &[Cell], radius: u32, out: &mut Vec<u8>) {
    out.clear();
    let r = radius as i64;
    let d = grid.dims();
    for p in positions {
        for dr in -r..=r {
            for dc in -r..=r {
                let (row, col) = (p.row as i64 + dr, p.col as i64 + dc);
                let blocked = row < 0
                    || col < 0
                    || row >= d.height as i64
                    || col >= d.width as i64
                    || grid.blocked_at(Cell::new(row as u32, col as u32));
                out.push(blocked as u8);
            }
        }
    }
}

/// Writes agent windows from an occupancy array (`occ[idx] != u32::MAX` = agent there).
pub fn agent_windows(dims: Dims, occ: &[u32], positions: &[Cell], radius: u32, out: &mut Vec<u8>) {
    out.clear();
    let r = radius as i64;
    for p in positions {
        for dr in -r..=r {
            for dc in -r..=r {
                let (row, col) = (p.row as i64 + dr, p.col as i64 + dc);
                let inside =
                    row >= 0 && col >= 0 && row < dims.height as i64 && col < dims.width as i64;
                let agent =
                    inside && occ[dims.idx(Cell::new(row as u32, col as u32)) as usize] != u32::MAX;
                out.push(agent as u8);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn goal_projection_clips_to_border() {
        let c = Cell::new(10, 10);
        assert_eq!(goal_in_window(c, Cell::new(11, 9), 4), (5, 3));
        assert_eq!(goal_in_window(c, Cell::new(0, 30), 4), (0, 8));
        assert_eq!(goal_in_window(c, Cell::new(10, 10), 4), (4, 4));
    }

    #[test]
    fn window_offsets() {
        let c = Cell::new(1, 1);
        assert_eq!(window_offset(c, Cell::new(1, 1), 1), Some(4));
        assert_eq!(window_offset(c, Cell::new(0, 0), 1), Some(0));
        assert_eq!(window_offset(c, Cell::new(3, 1), 1), None);
    }
}
