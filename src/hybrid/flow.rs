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
//! [`super::flow_tables::FlowTables`].

use crate::distance::{EdgeCosts, FLOW_SCALE, MAX_EXTRA_STEPS};
use crate::grid::{Action, Dims};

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

/// `x.round() as u16` for `x` in `0..=u16::MAX`, without the library call `round` is on
/// the baseline x86-64 target (it was a tenth of the traffic record's time): the fraction
/// `x - trunc(x)` is exact below 2^23, so halves round up exactly as `round` does.
#[inline]
fn round_half_up(x: f32) -> u16 {
    let t = x as u16;
    t + u16::from(x - t as f32 >= 0.5)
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

    /// [`FlowField::new`], sized and written for a map of `dims` when it will be kept
    /// (`used`; [`FlowField::prepare`]).
    pub fn for_map(weight: f32, decay: f32, dims: Dims, used: bool) -> Self {
        let mut flow = FlowField::new(weight, decay);
        if used {
            flow.prepare(dims);
        }
        flow
    }

    /// Sizes the (empty) record for a map of `dims` and writes it once, so that the first
    /// step neither allocates it nor takes its page faults: on a 340 x 164 floor that was
    /// about a millisecond of a 1,000-robot first step, which no step budget can cut.
    pub fn prepare(&mut self, dims: Dims) {
        if self.out.len() != dims.len() {
            self.out.clear();
            self.out.resize(dims.len(), [0.0; 4]);
            self.extra.clear();
            self.extra.resize(dims.len(), [0; 4]);
        }
    }

    /// Decays the record and adds one step's moves: `from[k]` is the cell agent `k` left
    /// (`u32::MAX` for an inactive agent), `actions[k]` what it was sent.
    pub fn record(&mut self, dims: Dims, from: &[u32], actions: &[Action]) {
        self.prepare(dims);
        // A cell nobody left lately holds zeros, and they stay zeros (most of a big floor:
        // its shelves and the aisles nobody took).
        for cell in &mut self.out {
            if *cell != [0.0; 4] {
                for x in cell.iter_mut() {
                    *x *= self.decay;
                }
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
            if *o == [0.0; 4] {
                *e = [0; 4];
                continue;
            }
            for d in 0..4 {
                e[d] = round_half_up((o[d] * scale).clamp(0.0, cap));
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
}

impl EdgeCosts for FlowField {
    /// What the traffic out of `cell` in each direction adds to the opposite move into
    /// `cell`.
    #[inline]
    fn extras(&self, cell: u32) -> [u16; 4] {
        self.extra.get(cell as usize).copied().unwrap_or([0; 4])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::distance::{contraflow_distances, Around, ContraflowSearch};
    use crate::grid::Passability;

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
    fn the_search_around_an_agent_matches_the_full_search_there() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let mut search = ContraflowSearch::default();
        let mut around = Around::default();
        for trial in 0..40 {
            // Square and oblong maps (rows and columns are the search's own arithmetic).
            let (w, h) = if trial % 2 == 0 { (24, 24) } else { (31, 13) };
            let map = &crate::maps::random_grid(w, h, 0.3, trial).unwrap();
            let dims = map.dims();
            let mut flow = FlowField::new(1.5, 0.9);
            for _ in 0..5 {
                let from: Vec<u32> = (0..60)
                    .map(|_| rng.random_range(0..dims.len() as u32))
                    .collect();
                let acts: Vec<Action> = (0..60)
                    .map(|_| Action::from_index(rng.random_range(0..5)).unwrap())
                    .collect();
                flow.record(dims, &from, &acts);
            }
            let goal = rng.random_range(0..dims.len() as u32);
            let full = contraflow_distances(map, goal, &flow);
            let center = rng.random_range(0..dims.len() as u32);
            let radius = rng.random_range(0..6);
            search.around(map, goal, &flow, center, radius, &mut around, None);
            // The ball: what a walk of `radius` moves from the centre reaches.
            let mut depth = vec![u32::MAX; dims.len()];
            depth[center as usize] = 0;
            let mut queue = std::collections::VecDeque::from([center]);
            while let Some(v) = queue.pop_front() {
                for a in Action::MOVES {
                    match dims.step(v, a) {
                        Some(u) if !map.is_blocked(u) && depth[u as usize] == u32::MAX => {
                            depth[u as usize] = depth[v as usize] + 1;
                            queue.push_back(u);
                        }
                        _ => {}
                    }
                }
            }
            for u in 0..dims.len() as u32 {
                let inside = depth[u as usize] <= radius;
                assert_eq!(around.covers(u), inside, "trial {trial} cell {u}");
                assert_eq!(around.depth(u), Some(depth[u as usize]).filter(|_| inside));
                if inside {
                    let want = Some(full[u as usize]).filter(|&d| d != u32::MAX);
                    assert_eq!(around.get(u), want, "trial {trial} cell {u}");
                }
            }
        }
    }

    #[test]
    fn the_traffic_record_rounds_as_round_does() {
        let mut x = 0.0f32;
        while x <= 1100.0 {
            assert_eq!(round_half_up(x), x.round() as u16, "{x}");
            x = f32::from_bits(x.to_bits() + 997);
        }
        for x in [0.5, 1.5, 2.5, 0.49999997, 1023.5, 1024.0, 16.0, 15.999999] {
            assert_eq!(round_half_up(x), x.round() as u16, "{x}");
        }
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
