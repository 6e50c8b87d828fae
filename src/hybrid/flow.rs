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

    /// [`FlowField::extra`] in the four directions (up, down, left, right).
    #[inline]
    fn extras(&self, cell: u32) -> [u16; 4] {
        self.extra.get(cell as usize).copied().unwrap_or([0; 4])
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
    /// [`ContraflowSearch::around`]'s queue: rows and columns (see [`pack`]).
    near: Vec<Vec<u64>>,
    /// [`ContraflowSearch::around`]'s breadth-first search of the ball.
    ball: Vec<u64>,
    /// [`ContraflowSearch::around`]'s tentative distances, each with the number of the
    /// search that set it (an older number: not reached yet).
    dist: Vec<(u32, u32)>,
    /// The number of the last search of [`ContraflowSearch::around`].
    search: u32,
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

/// What [`ContraflowSearch::around`] settles: the cells an agent at `center` can reach in
/// at most `radius` moves on the view the table was built on (the *ball*), their exact
/// contraflow distances, in a square of side `2 * radius + 1`.
#[derive(Clone, Debug, Default)]
pub struct Around {
    width: u32,
    center: u32,
    radius: u32,
    values: Vec<u32>,
    /// Moves from the centre, per cell of the square (`u32::MAX`: not in the ball).
    depth: Vec<u32>,
}

impl Around {
    /// `cell`'s place in the square, if it lies within Manhattan `radius` of the centre.
    fn slot(&self, cell: u32) -> Option<usize> {
        if self.width == 0 || manhattan(self.width, cell, self.center) > self.radius {
            return None;
        }
        let side = 2 * self.radius + 1;
        let (r, c) = (cell / self.width, cell % self.width);
        let (r0, c0) = (self.center / self.width, self.center % self.width);
        Some(((r + self.radius - r0) * side + (c + self.radius - c0)) as usize)
    }

    /// The moves from the centre to `cell` on the view the table was built on, when
    /// `cell` is in the ball (its value is exact).
    pub fn depth(&self, cell: u32) -> Option<u32> {
        let k = self.slot(cell)?;
        self.depth.get(k).copied().filter(|&d| d != u32::MAX)
    }

    /// Whether `cell` lies in the ball (its value is exact).
    pub fn covers(&self, cell: u32) -> bool {
        self.depth(cell).is_some()
    }

    /// The exact distance of a covered `cell` (`None` when unreachable or not covered).
    pub fn get(&self, cell: u32) -> Option<u32> {
        let k = self.slot(cell)?;
        self.depth.get(k).filter(|&&d| d != u32::MAX)?;
        Some(self.values[k]).filter(|&d| d != u32::MAX)
    }

    /// The ball's centre.
    pub fn center(&self) -> u32 {
        self.center
    }
}

/// A row and a column as one queue entry of [`ContraflowSearch::around`].
#[inline]
fn pack(r: u32, c: u32) -> u64 {
    (r as u64) << 32 | c as u64
}

fn manhattan(width: u32, a: u32, b: u32) -> u32 {
    let (ar, ac, br, bc) = (a / width, a % width, b / width, b % width);
    ar.abs_diff(br) + ac.abs_diff(bc)
}

impl ContraflowSearch {
    /// The contraflow distances of [`contraflow_distances`], but only of the cells that an
    /// agent at `center` can reach in `radius` moves on `map` (the ones it can ask about in
    /// its next `radius` steps: the [`Around`] ball), into `out`; returns how many cells
    /// the search settled. An A* from the goal towards the ball (`h` = the Manhattan
    /// distance to the disc of `radius` round `center`, in steps: consistent, since every
    /// move costs at least a step), so that a far goal costs about the cells between it
    /// and the agent instead of the whole map; it stops once every cell of the ball is
    /// settled. The values are exactly those of the full search: a cell's distance is
    /// final when A* with a consistent heuristic settles it.
    /// Past `deadline` (the step budget) it gives up: `None`, and `out` holds nothing.
    ///
    /// This is the largest part of a step (a quarter of its agents rebuild a table each
    /// step), so its loop never divides (the queue holds rows and columns, and its ring of
    /// buckets is a power of two) and its tentative distances carry the search's number
    /// instead of being cleared over the whole map each time: 0.78x of the time of the
    /// first version on 40x40 (`cargo bench --bench planners -- around`).
    #[allow(clippy::too_many_arguments)]
    pub fn around<P: Passability + ?Sized>(
        &mut self,
        map: &P,
        goal: u32,
        flow: &FlowField,
        center: u32,
        radius: u32,
        out: &mut Around,
        deadline: Option<std::time::Instant>,
    ) -> Option<usize> {
        let (w, height) = (map.width(), map.height());
        let side = 2 * radius + 1;
        out.width = w;
        out.center = center;
        out.radius = radius;
        out.values.clear();
        out.values.resize((side * side) as usize, u32::MAX);
        let len = w as usize * height as usize;
        if self.dist.len() != len || self.search == u32::MAX {
            self.dist.clear();
            self.dist.resize(len, (0, u32::MAX));
            self.search = 0;
        }
        self.search += 1;
        let stamp = self.search;
        let dist = &mut self.dist;
        let (cr, cc) = (center / w, center % w);
        let kof = |r: u32, c: u32| ((r + radius - cr) * side + (c + radius - cc)) as usize;
        // The ball: a breadth-first search of `radius` moves from the centre (which is
        // where the agent stands, so it is expanded even if the view says blocked). Only
        // its open cells are settled; a cell of the Manhattan disc behind a wall is not,
        // since the agent cannot stand on it before the next rebuild, and settling it
        // could take the search round the wall or, for a closed pocket, over the whole map.
        out.depth.clear();
        out.depth.resize((side * side) as usize, u32::MAX);
        out.depth[kof(cr, cc)] = 0;
        let ball = &mut self.ball;
        ball.clear();
        ball.push(pack(cr, cc));
        let mut left = usize::from(!map.is_blocked(center));
        let mut head = 0;
        while head < ball.len() {
            let (r, c) = ((ball[head] >> 32) as u32, ball[head] as u32);
            head += 1;
            let d = out.depth[kof(r, c)];
            if d == radius {
                continue;
            }
            let steps = [
                (r > 0).then(|| (r - 1, c)),
                (r + 1 < height).then(|| (r + 1, c)),
                (c > 0).then(|| (r, c - 1)),
                (c + 1 < w).then(|| (r, c + 1)),
            ];
            for (nr, nc) in steps.into_iter().flatten() {
                let k = kof(nr, nc);
                if out.depth[k] == u32::MAX && !map.is_blocked(nr * w + nc) {
                    out.depth[k] = d + 1;
                    ball.push(pack(nr, nc));
                    left += 1;
                }
            }
        }
        if left == 0 || map.is_blocked(goal) {
            return Some(0);
        }
        let h =
            |r: u32, c: u32| FLOW_SCALE * (r.abs_diff(cr) + c.abs_diff(cc)).saturating_sub(radius);
        // f grows by at most a move's cost plus one step of the heuristic per move; a
        // power of two of buckets, so that finding an entry's bucket masks, not divides.
        let buckets = &mut self.near;
        let ring =
            (((1 + MAX_EXTRA_STEPS) * FLOW_SCALE + FLOW_SCALE + 1) as usize).next_power_of_two();
        if buckets.len() != ring {
            buckets.clear();
            buckets.resize_with(ring, Vec::new);
        }
        let mask = ring as u32 - 1;
        // Queue entries are a cell's row and column, so that nothing in the loop divides.
        let (gr, gc) = (goal / w, goal % w);
        dist[goal as usize] = (stamp, 0);
        let mut at = h(gr, gc);
        buckets[(at & mask) as usize].push(pack(gr, gc));
        let (mut queued, mut settled) = (1usize, 0usize);
        'search: while queued > 0 {
            let slot = (at & mask) as usize;
            while let Some(rc) = buckets[slot].pop() {
                queued -= 1;
                let (r, c) = ((rc >> 32) as u32, rc as u32);
                let v = r * w + c;
                let g = dist[v as usize].1;
                if g + h(r, c) != at {
                    continue; // a stale entry: v was reached more cheaply since
                }
                settled += 1;
                if settled % 256 == 0 && deadline.is_some_and(|d| std::time::Instant::now() >= d) {
                    buckets.iter_mut().for_each(Vec::clear);
                    out.values.clear();
                    return None;
                }
                if r.abs_diff(cr) + c.abs_diff(cc) <= radius {
                    let k = kof(r, c);
                    if out.depth[k] != u32::MAX {
                        out.values[k] = g;
                        left -= 1;
                        if left == 0 {
                            break 'search;
                        }
                    }
                }
                // The moves u -> v from the neighbours in action order (up, down, left,
                // right of v); a move's contraflow is the traffic out of v towards u.
                let extra = flow.extras(v);
                macro_rules! relax {
                    ($u:expr, $ur:expr, $uc:expr, $d:expr) => {
                        let u = $u;
                        if !map.is_blocked(u) {
                            let ng = g + FLOW_SCALE + extra[$d] as u32;
                            let e = &mut dist[u as usize];
                            if e.0 != stamp || ng < e.1 {
                                *e = (stamp, ng);
                                buckets[((ng + h($ur, $uc)) & mask) as usize].push(pack($ur, $uc));
                                queued += 1;
                            }
                        }
                    };
                }
                if r > 0 {
                    relax!(v - w, r - 1, c, 0);
                }
                if r + 1 < height {
                    relax!(v + w, r + 1, c, 1);
                }
                if c > 0 {
                    relax!(v - 1, r, c - 1, 2);
                }
                if c + 1 < w {
                    relax!(v + 1, r, c + 1, 3);
                }
            }
            at += 1;
        }
        if queued > 0 {
            buckets.iter_mut().for_each(Vec::clear);
        }
        Some(settled)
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
