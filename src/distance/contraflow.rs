//! Contraflow distance tables: shortest paths where a move costs a step plus an extra
//! that depends on the move ([`EdgeCosts`]; the hybrid's traffic record charges for
//! oncoming traffic, see `hybrid::flow`). Two searches: the whole map
//! ([`contraflow_distances`], Dial's bucket queue), and only the ball an agent can reach
//! before its table is rebuilt ([`ContraflowSearch::around`], an A* from the goal that
//! stops once the ball is settled: a bounded table, grown again when the agent walks out
//! of it).

use crate::grid::{Action, Dims, Passability};

/// Contraflow distances count in this fraction of a step (integers, so that a search can
/// use a bucket queue and equal distances compare equal).
pub const FLOW_SCALE: u32 = 16;

/// The most a move's contraflow adds to its cost, in steps (a passage that busy is as good
/// as closed; the cap keeps the bucket queue small).
pub const MAX_EXTRA_STEPS: u32 = 64;

/// What a move into a cell costs beyond its step.
pub trait EdgeCosts {
    /// The extra cost, in [`FLOW_SCALE`] units and at most `MAX_EXTRA_STEPS * FLOW_SCALE`,
    /// of the moves into `cell` from its neighbour above, below, to the left and to the
    /// right, in that order (the order of [`Action::MOVES`]).
    fn extras(&self, cell: u32) -> [u16; 4];
}

/// The cost of reaching `goal` from every cell of `map`, in [`FLOW_SCALE`] units, when the
/// move `u -> v` costs `1 + flow.extras(v)[direction v -> u] / FLOW_SCALE` steps (with the
/// hybrid's traffic record, `1 + weight * out(v, direction v -> u)` (the extra
/// rounded to a unit and capped at 64 steps; `u32::MAX`: unreachable). With an empty
/// record these are the BFS distances times [`FLOW_SCALE`].
///
/// ```
/// use chs::grid::{Action, Dims};
/// use chs::distance::{contraflow_distances, FLOW_SCALE};
/// use chs::hybrid::FlowField;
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
pub fn contraflow_distances<P: Passability + ?Sized, C: EdgeCosts + ?Sized>(
    map: &P,
    goal: u32,
    flow: &C,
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
    pub fn run<P: Passability + ?Sized, C: EdgeCosts + ?Sized>(
        &mut self,
        map: &P,
        goal: u32,
        flow: &C,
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
                    let nd = at + FLOW_SCALE + flow.extras(v)[a.index() as usize - 1] as u32;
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
    ///
    /// Why it is one long function: the ball's breadth-first search and the A* share the
    /// square's indexing and the stamped distances, and the A*'s loop with its `relax!`
    /// expansion is the hot path measured above, kept as it was measured; the two halves
    /// only make sense together.
    #[allow(clippy::too_many_arguments)]
    pub fn around<P: Passability + ?Sized, C: EdgeCosts + ?Sized>(
        &mut self,
        map: &P,
        goal: u32,
        flow: &C,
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
