//! Contraflow-aware distances for the inheritance's ranking (beyond the paper).
//!
//! D* Lite plans every agent's shortest path on its own, so where streams of agents cross a
//! narrow part of the map in both directions they all pick the same lanes, and priority
//! inheritance then pushes the oncoming streams back and forth: the failed instances at
//! 40x40, 30 %, 128 agents were such jams. As in traffic-flow guidance for lifelong MAPF
//! (Chen et al., AAAI 2024), a move here costs more where the fleet recently moved the
//! opposite way, so the two directions of a stream settle into different lanes and agents
//! go round a jammed passage where a detour is not much longer.
//!
//! [`FlowField`] records, per cell and direction, the moves the controller sent out of the
//! cell, decayed every step. A table ([`contraflow_distances`]) is one shortest-path search from
//! an agent's goal on its view (unknown cells free, as D* Lite plans) where the move
//! `u -> v` costs `1 + weight * (recent moves v -> u)`; the hybrid keeps one per agent in
//! [`super::distances::FlowTables`].

use crate::grid::{Action, Dims, Passability};

/// Contraflow distances count in this fraction of a step (integers, so that a search can
/// use a bucket queue and equal distances compare equal).
pub const FLOW_SCALE: u32 = 16;

/// The most a move's contraflow adds to its cost, in steps (a passage that busy is as good
/// as closed; the cap keeps the bucket queue small).
const MAX_EXTRA_STEPS: u32 = 64;

/// Recent traffic: per cell, the decayed count of moves sent out of it in each direction,
/// and what that adds to the cost of the opposite moves.
///
/// Why a record of moves and not of positions: what jams a passage is two streams meeting
/// head on, which only the direction of the moves tells apart from one dense stream.
#[derive(Clone, Debug)]
pub struct FlowField {
    weight: f32,
    decay: f32,
    out: Vec<[f32; 4]>,
    /// `round(weight * out * FLOW_SCALE)`, capped: kept with `out` so that the searches of
    /// a step (one per agent) only look it up.
    extra: Vec<[u16; 4]>,
}

/// `Up`, `Down`, `Left`, `Right` as 0..4 (`Wait` has no direction).
fn direction(a: Action) -> Option<usize> {
    (a != Action::Wait).then(|| a.index() as usize - 1)
}

impl FlowField {
    /// An empty record: a move costs `weight` more per recent move the opposite way, and
    /// `decay` of the record survives each step.
    pub fn new(weight: f32, decay: f32) -> Self {
        FlowField {
            weight,
            decay,
            out: Vec::new(),
            extra: Vec::new(),
        }
    }

    /// Decays the record and adds one step's moves: `from[k]` is the cell agent `k` left
    /// (`u32::MAX` for an inactive agent), `actions[k]` what it was sent.
    pub fn record(&mut self, dims: Dims, from: &[u32], actions: &[Action]) {
        if self.out.len() != dims.len() {
            self.out = vec![[0.0; 4]; dims.len()];
            self.extra = vec![[0; 4]; dims.len()];
        }
        for cell in &mut self.out {
            for x in cell.iter_mut() {
                *x *= self.decay;
            }
        }
        for (&u, &a) in from.iter().zip(actions) {
            if let (true, Some(d)) = (u != u32::MAX, direction(a)) {
                self.out[u as usize][d] += 1.0;
            }
        }
        let scale = self.weight * FLOW_SCALE as f32;
        let cap = (MAX_EXTRA_STEPS * FLOW_SCALE) as f32;
        for (e, o) in self.extra.iter_mut().zip(&self.out) {
            for d in 0..4 {
                e[d] = (o[d] * scale).round().clamp(0.0, cap) as u16;
            }
        }
    }

    /// The decayed count of moves out of `cell` in direction `a`.
    pub fn out(&self, cell: u32, a: Action) -> f32 {
        match (self.out.get(cell as usize), direction(a)) {
            (Some(c), Some(d)) => c[d],
            _ => 0.0,
        }
    }

    /// What the traffic out of `cell` in direction `a` adds to the opposite move into
    /// `cell`, in [`FLOW_SCALE`] units.
    fn extra(&self, cell: u32, a: Action) -> u32 {
        match (self.extra.get(cell as usize), direction(a)) {
            (Some(c), Some(d)) => c[d] as u32,
            _ => 0,
        }
    }
}

/// The cost of reaching `goal` from every cell of `map`, in [`FLOW_SCALE`] units, when the
/// move `u -> v` costs `1 + weight * flow.out(v, direction v -> u)` steps (the extra
/// rounded to a unit and capped at 64 steps; `u32::MAX`: unreachable). With an empty
/// record these are the BFS distances times [`FLOW_SCALE`].
///
/// ```
/// use chs::grid::{Action, Dims};
/// use chs::hybrid::{contraflow_distances, FlowField, FLOW_SCALE};
///
/// // One row of four cells; the goal is at the right end.
/// let map = chs::maps::parse_ascii("....").unwrap();
/// let dims = Dims { width: 4, height: 1 };
/// let mut flow = FlowField::new(1.0, 0.9);
/// assert_eq!(contraflow_distances(&map, 3, &flow)[0], 3 * FLOW_SCALE);
/// // An agent just moved left out of cell 2: moving right into it now costs two steps.
/// flow.record(dims, &[2], &[Action::Left]);
/// assert_eq!(contraflow_distances(&map, 3, &flow)[0], 4 * FLOW_SCALE);
/// ```
pub fn contraflow_distances<P: Passability + ?Sized>(
    map: &P,
    goal: u32,
    flow: &FlowField,
) -> Vec<u32> {
    let mut dist = Vec::new();
    ContraflowSearch::default().run(map, goal, flow, &mut dist);
    dist
}

/// The bucket queue of [`contraflow_distances`] (Dial's algorithm: a ring of buckets over
/// the integer costs), kept between searches so that a search allocates nothing.
#[derive(Clone, Debug, Default)]
pub struct ContraflowSearch {
    buckets: Vec<Vec<u32>>,
}

impl ContraflowSearch {
    /// [`contraflow_distances`] into `dist` (resized to the map).
    pub fn run<P: Passability + ?Sized>(
        &mut self,
        map: &P,
        goal: u32,
        flow: &FlowField,
        dist: &mut Vec<u32>,
    ) {
        let dims = Dims {
            width: map.width(),
            height: map.height(),
        };
        dist.clear();
        dist.resize(dims.len(), u32::MAX);
        if map.is_blocked(goal) {
            return;
        }
        // A move costs at most FLOW_SCALE + the cap, so that many buckets and one more
        // never let a new entry land in the bucket being emptied.
        let buckets = &mut self.buckets;
        buckets.resize_with(((1 + MAX_EXTRA_STEPS) * FLOW_SCALE + 1) as usize, Vec::new);
        let ring = buckets.len() as u32;
        dist[goal as usize] = 0;
        buckets[0].push(goal);
        let (mut at, mut queued) = (0u32, 1usize);
        while queued > 0 {
            let slot = (at % ring) as usize;
            while let Some(v) = buckets[slot].pop() {
                queued -= 1;
                if dist[v as usize] != at {
                    continue; // a stale entry: v was reached more cheaply since
                }
                for a in Action::MOVES {
                    let Some(u) = dims.step(v, a) else { continue };
                    if map.is_blocked(u) {
                        continue;
                    }
                    // The move u -> v; its contraflow is the traffic out of v towards u.
                    let nd = at + FLOW_SCALE + flow.extra(v, a);
                    if nd < dist[u as usize] {
                        dist[u as usize] = nd;
                        buckets[(nd % ring) as usize].push(u);
                        queued += 1;
                    }
                }
            }
            at += 1;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn opposite_traffic_moves_the_route_to_the_other_lane() {
        // Two parallel lanes from left to right. Agents recently came left along the top
        // lane, so an agent going right is cheaper on the bottom one.
        let map = crate::maps::parse_ascii(".....\n.....").unwrap();
        let dims = map.dims();
        let goal = dims.idx(crate::grid::Cell::new(0, 4));
        let mut flow = FlowField::new(1.0, 0.95);
        let plain = contraflow_distances(&map, goal, &flow);
        let at = |r, c| dims.idx(crate::grid::Cell::new(r, c)) as usize;
        let (top, bottom, start) = (at(0, 1), at(1, 1), at(1, 0));
        // Without traffic both first steps are equally good.
        let k = FLOW_SCALE;
        assert_eq!(plain[top], plain[bottom] - k);
        assert_eq!(plain[start], 5 * k);
        let from: Vec<u32> = (1..4)
            .map(|c| dims.idx(crate::grid::Cell::new(0, c)))
            .collect();
        for _ in 0..3 {
            flow.record(dims, &from, &[Action::Left; 3]);
        }
        let d = contraflow_distances(&map, goal, &flow);
        // Along the bottom lane nothing changed; along the top every step costs more.
        assert_eq!(d[start], 5 * k);
        assert!(d[at(0, 0)] > 5 * k);
        // Decay: the record fades once the traffic stops.
        for _ in 0..200 {
            flow.record(dims, &[], &[]);
        }
        let faded = contraflow_distances(&map, goal, &flow);
        assert_eq!(faded[at(0, 0)], 4 * k);
    }

    #[test]
    fn waits_and_inactive_agents_leave_no_traffic() {
        let dims = Dims {
            width: 3,
            height: 1,
        };
        let mut flow = FlowField::new(1.0, 0.9);
        flow.record(dims, &[1, u32::MAX], &[Action::Wait, Action::Right]);
        for a in Action::ALL {
            for c in 0..3 {
                assert_eq!(flow.out(c, a), 0.0);
            }
        }
    }
}
