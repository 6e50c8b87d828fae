//! LaCAM (Okumura, AAAI 2023): a complete search over joint configurations that uses PIBT
//! as its successor generator. Full-information and centralised, like PIBT, but it does not
//! get stuck where PIBT livelocks (two agents that must pass in a dead-end corridor).
//!
//! Where agents that reach their goal leave (POGEMA's `finish`, `vanish`), a configuration
//! marks them [`GONE`] and the goal is the configuration where everyone is gone; where they
//! stay (`nothing`), the goal is everyone on their goal at once. The search is a
//! [`Search`] that can stop after any number of configurations and resume later (the
//! hybrid's never-stuck fallback spreads it over steps under a step budget); [`solve`] runs
//! one to the end.

use super::pibt::Pibt;
use crate::grid::{Grid, Passability};
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::collections::{HashMap, VecDeque};

/// An agent that has arrived and left the map.
pub const GONE: u32 = u32::MAX;

struct LowNode {
    constraints: Vec<(usize, u32)>,
}

struct HighNode {
    config: Vec<u32>,
    parent: Option<usize>,
    priority: Vec<f64>,
    order: Vec<usize>,
    /// The agents in the order the low level constrains them: `order`, or with
    /// [`Search::with_focus`] the focused agents first.
    constrain: Vec<usize>,
    tree: VecDeque<LowNode>,
}

/// Search limits.
#[derive(Clone, Copy, Debug)]
pub struct LacamLimits {
    /// Give up after this many distinct configurations.
    pub max_nodes: usize,
    /// Give up after this many low-level expansions (PIBT calls): each pushes up to five
    /// constraint sets, so a search whose goal cannot be reached grows its low-level trees
    /// without bound while finding no new configuration.
    pub max_expansions: usize,
}

impl Default for LacamLimits {
    fn default() -> Self {
        LacamLimits {
            max_nodes: 200_000,
            max_expansions: usize::MAX,
        }
    }
}

/// Where a [`Search`] stands after [`Search::run`].
#[derive(Clone, Debug, PartialEq)]
pub enum Status {
    /// The configurations from the start to the goal (each a cell per agent, or [`GONE`]).
    Solved(Vec<Vec<u32>>),
    /// Stopped by the caller's bound; call [`Search::run`] again to go on.
    Running,
    /// The limit on configurations was reached, or every configuration was explored.
    Failed,
}

/// One LaCAM search, resumable: its open list and explored configurations persist between
/// calls to [`Search::run`].
pub struct Search {
    goals: Vec<u32>,
    vanish: bool,
    /// Per agent, the distance to its goal it must be at or within in a goal
    /// configuration (`None`: anywhere); `None` for all: everyone on (or gone from) its goal.
    targets: Option<Vec<Option<u32>>>,
    limits: LacamLimits,
    rng: ChaCha8Rng,
    nodes: Vec<HighNode>,
    explored: HashMap<Vec<u32>, usize>,
    open: Vec<usize>,
    live: Vec<bool>,
    from: Vec<u32>,
    expansions: usize,
    /// With [`Search::with_shortcuts`]: each configuration's successors found so far
    /// (generated, or found again), to return the fewest steps among them.
    edges: Option<Vec<Vec<usize>>>,
    /// With [`Search::with_focus`]: each agent's rank in the low level's constraint order.
    focus: Option<Vec<u32>>,
}

impl Search {
    /// A search from `starts` ([`GONE`] for an agent already gone) to `goals`; with
    /// `vanish`, an agent on its goal leaves. `pibt` must hold distance tables to `goals`.
    pub fn new(
        grid: &Grid,
        starts: &[u32],
        goals: &[u32],
        vanish: bool,
        pibt: &Pibt,
        limits: LacamLimits,
        seed: u64,
    ) -> Search {
        let n = starts.len();
        let mut s = Search {
            goals: goals.to_vec(),
            vanish,
            targets: None,
            limits,
            rng: ChaCha8Rng::seed_from_u64(seed ^ 0x1aca),
            nodes: Vec::new(),
            explored: HashMap::new(),
            open: vec![0],
            live: vec![false; n],
            from: vec![0; n],
            expansions: 0,
            edges: None,
            focus: None,
        };
        let mut start = starts.to_vec();
        s.normalise(&mut start);
        let root = s.node(grid, start.clone(), None, pibt);
        s.nodes.push(root);
        s.explored.insert(start, 0);
        s
    }

    /// A goal configuration is one where each agent with `Some(d)` in `targets` is within
    /// `d` moves of its goal (by `pibt`'s distances) or gone, the others anywhere: a
    /// stalled group is free once each of its stalled agents has gained enough.
    pub fn with_targets(mut self, targets: Vec<Option<u32>>) -> Search {
        self.targets = Some(targets);
        self
    }

    /// Returns the shortest path, in steps, through the configurations the search
    /// connected (a configuration generated again links its parent too), instead of the
    /// depth-first branch that reached the goal: LaCAM's first solution can wander, and
    /// this is LaCAM*'s rewiring with every step costing one.
    pub fn with_shortcuts(mut self) -> Search {
        self.edges = Some(vec![Vec::new()]);
        self
    }

    /// The low level constrains agents by ascending `rank` (ties by priority), instead of
    /// by priority alone: LaCAM's constraint tree grows five-fold with each agent before the
    /// one constrained, so the agents a way out depends on come first. The root is made
    /// again with this order.
    pub fn with_focus(mut self, rank: Vec<u32>) -> Search {
        self.focus = Some(rank);
        let root = &mut self.nodes[0];
        root.constrain = constrain_order(&root.order, self.focus.as_deref());
        self
    }

    /// Configurations generated so far.
    pub fn nodes(&self) -> usize {
        self.nodes.len()
    }

    fn normalise(&self, c: &mut [u32]) {
        if self.vanish {
            for (ci, &g) in c.iter_mut().zip(&self.goals) {
                if *ci != GONE && *ci == g {
                    *ci = GONE;
                }
            }
        }
    }

    fn is_goal(&self, config: &[u32], pibt: &Pibt) -> bool {
        if let Some(t) = &self.targets {
            return config
                .iter()
                .zip(t)
                .enumerate()
                .all(|(i, (&c, t))| match t {
                    None => true,
                    Some(d) => c == GONE || pibt.distance(i, c) <= *d,
                });
        }
        if self.vanish {
            config.iter().all(|&c| c == GONE)
        } else {
            config == self.goals.as_slice()
        }
    }

    fn node(&self, grid: &Grid, config: Vec<u32>, parent: Option<usize>, pibt: &Pibt) -> HighNode {
        let n = config.len();
        let prev = parent.map(|p| self.nodes[p].priority.as_slice());
        let priority: Vec<f64> = (0..n)
            .map(|i| {
                if config[i] == GONE {
                    0.0
                } else if !self.vanish && config[i] == self.goals[i] {
                    // On its goal, staying: it yields (keeping its tie-break), as in PIBT.
                    prev.map_or(0.0, |p| p[i].fract())
                } else {
                    match prev {
                        // Agents that keep waiting for their goal climb in priority.
                        Some(p) => p[i] + 1.0,
                        None => pibt.distance(i, config[i]) as f64 / (grid.len() as f64),
                    }
                }
            })
            .collect();
        let mut order: Vec<usize> = (0..n).filter(|&i| config[i] != GONE).collect();
        order.sort_by(|&a, &b| priority[b].total_cmp(&priority[a]));
        let mut tree = VecDeque::new();
        tree.push_back(LowNode {
            constraints: Vec::new(),
        });
        HighNode {
            constrain: constrain_order(&order, self.focus.as_deref()),
            config,
            parent,
            priority,
            order,
            tree,
        }
    }

    /// Goes on with the search for at most `budget` more low-level expansions (each one
    /// PIBT call), or while `in_time()` holds (asked every 16 expansions).
    pub fn run(
        &mut self,
        grid: &Grid,
        pibt: &mut Pibt,
        budget: usize,
        in_time: impl Fn() -> bool,
    ) -> Status {
        let mut spent = 0;
        while let Some(&top) = self.open.last() {
            if self.is_goal(&self.nodes[top].config, pibt) {
                return Status::Solved(self.path_to(top));
            }
            if self.nodes.len() >= self.limits.max_nodes
                || self.expansions >= self.limits.max_expansions
            {
                return Status::Failed;
            }
            if spent >= budget || (spent % 16 == 15 && !in_time()) {
                return Status::Running;
            }
            spent += 1;
            self.expansions += 1;
            let Some(low) = self.nodes[top].tree.pop_front() else {
                self.open.pop();
                continue;
            };
            self.expand_low(grid, top, &low);
            let Some(next) = self.successor(grid, pibt, top, &low) else {
                continue;
            };
            if let Some(&id) = self.explored.get(&next) {
                if let Some(e) = &mut self.edges {
                    e[top].push(id);
                }
                self.open.push(id);
                continue;
            }
            let id = self.nodes.len();
            let node = self.node(grid, next.clone(), Some(top), pibt);
            self.nodes.push(node);
            if let Some(e) = &mut self.edges {
                e[top].push(id);
                e.push(Vec::new());
            }
            self.explored.insert(next, id);
            self.open.push(id);
        }
        Status::Failed
    }
}

impl Search {
    /// LaCAM's low level: the next agent in node `top`'s order gets each of its possible
    /// cells as a constraint, one child each.
    fn expand_low(&mut self, grid: &Grid, top: usize, low: &LowNode) {
        let depth = low.constraints.len();
        if depth < self.nodes[top].constrain.len() {
            let i = self.nodes[top].constrain[depth];
            let here = self.nodes[top].config[i];
            let mut cands: Vec<u32> = std::iter::once(here)
                .chain(
                    grid.dims()
                        .neighbors(here)
                        .into_iter()
                        .filter(|&v| !grid.is_blocked(v)),
                )
                .collect();
            cands.shuffle(&mut self.rng);
            for v in cands {
                let mut c = low.constraints.clone();
                c.push((i, v));
                self.nodes[top].tree.push_back(LowNode { constraints: c });
            }
        }
    }

    /// The configuration PIBT generates from node `top` under `low`'s constraints
    /// (departed agents `GONE`, normalised), if any.
    fn successor(
        &mut self,
        grid: &Grid,
        pibt: &mut Pibt,
        top: usize,
        low: &LowNode,
    ) -> Option<Vec<u32>> {
        for i in 0..self.live.len() {
            self.live[i] = self.nodes[top].config[i] != GONE;
            self.from[i] = if self.live[i] {
                self.nodes[top].config[i]
            } else {
                0
            };
        }
        let order = self.nodes[top].order.clone();
        let mut next = pibt.generate(grid, &self.from, &self.live, &order, &low.constraints)?;
        for (c, &live) in next.iter_mut().zip(&self.live) {
            if !live {
                *c = GONE;
            }
        }
        self.normalise(&mut next);
        Some(next)
    }

    /// The configurations from the start to node `goal`: its branch, or with shortcuts
    /// the fewest steps through the connections found.
    fn path_to(&self, goal: usize) -> Vec<Vec<u32>> {
        let mut prev: Vec<usize> = Vec::new();
        let ids: Vec<usize> = match &self.edges {
            None => {
                let mut ids = Vec::new();
                let mut k = Some(goal);
                while let Some(i) = k {
                    ids.push(i);
                    k = self.nodes[i].parent;
                }
                ids
            }
            Some(edges) => {
                prev.resize(self.nodes.len(), usize::MAX);
                prev[0] = 0;
                let mut queue = VecDeque::from([0usize]);
                while let Some(u) = queue.pop_front() {
                    if u == goal {
                        break;
                    }
                    for &v in &edges[u] {
                        if prev[v] == usize::MAX {
                            prev[v] = u;
                            queue.push_back(v);
                        }
                    }
                }
                let mut ids = vec![goal];
                while let Some(&u) = ids.last() {
                    if u == 0 {
                        break;
                    }
                    ids.push(prev[u]);
                }
                ids
            }
        };
        ids.iter()
            .rev()
            .map(|&i| self.nodes[i].config.clone())
            .collect()
    }
}

/// The low level's constraint order: `order` (by priority), stably sorted by `focus`'s
/// rank where there is one.
fn constrain_order(order: &[usize], focus: Option<&[u32]>) -> Vec<usize> {
    let mut c = order.to_vec();
    if let Some(rank) = focus {
        c.sort_by_key(|&i| rank[i]);
    }
    c
}

/// Solves the instance from `starts` to `goals` on `grid`, arrived agents leaving. Returns
/// the configurations from the start to the all-gone one (each a cell per agent, or
/// [`GONE`]), or `None` when the limits were reached first.
pub fn solve(
    grid: &Grid,
    starts: &[u32],
    goals: &[u32],
    pibt: &mut Pibt,
    limits: LacamLimits,
    seed: u64,
) -> Option<Vec<Vec<u32>>> {
    let mut search = Search::new(grid, starts, goals, true, pibt, limits, seed);
    match search.run(grid, pibt, usize::MAX, || true) {
        Status::Solved(path) => Some(path),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::maps::{parse_ascii, Instance};

    fn check_solution(grid: &Grid, starts: &[u32], goals: &[u32], path: &[Vec<u32>]) {
        assert_eq!(
            path[0].iter().zip(starts).filter(|(a, b)| a != b).count(),
            0
        );
        assert!(path.last().unwrap().iter().all(|&c| c == GONE));
        for w in path.windows(2) {
            let (a, b) = (&w[0], &w[1]);
            let mut cells = std::collections::HashSet::new();
            for i in 0..a.len() {
                if a[i] == GONE {
                    assert_eq!(b[i], GONE, "a gone agent never returns");
                    continue;
                }
                let to = if b[i] == GONE { goals[i] } else { b[i] };
                assert!(grid.dims().manhattan(a[i], to) <= 1);
                assert!(!grid.is_blocked(to));
                if b[i] != GONE {
                    assert!(cells.insert(b[i]), "vertex conflict");
                }
                for j in 0..a.len() {
                    let to_j = if b[j] == GONE { goals[j] } else { b[j] };
                    if i != j && a[j] != GONE {
                        assert!(!(to == a[j] && to_j == a[i]), "swap conflict");
                    }
                }
            }
        }
    }

    #[test]
    fn solves_the_corridor_swap_that_pibt_cannot() {
        // Two agents must pass each other; the only passing place is the side pocket.
        let grid = parse_ascii(".@@@@\n.....\n").unwrap();
        let d = grid.dims();
        let starts = vec![
            d.idx(crate::grid::Cell::new(1, 1)),
            d.idx(crate::grid::Cell::new(1, 4)),
        ];
        let goals = vec![
            d.idx(crate::grid::Cell::new(1, 4)),
            d.idx(crate::grid::Cell::new(1, 1)),
        ];
        let mut pibt = Pibt::new(&grid, &goals, 0);
        let path =
            solve(&grid, &starts, &goals, &mut pibt, LacamLimits::default(), 0).expect("solvable");
        check_solution(&grid, &starts, &goals, &path);
    }

    #[test]
    fn solves_crowded_random_instances() {
        for seed in 0..5 {
            let inst = Instance::random(20, 0.3, 64, seed).unwrap();
            let g = &inst.grid;
            let starts: Vec<u32> = inst.starts.iter().map(|c| g.idx(*c)).collect();
            let goals: Vec<u32> = inst.goals.iter().map(|c| g.idx(*c)).collect();
            let mut pibt = Pibt::new(g, &goals, seed);
            let path = solve(g, &starts, &goals, &mut pibt, LacamLimits::default(), seed)
                .expect("solvable");
            check_solution(g, &starts, &goals, &path);
        }
    }

    #[test]
    fn staying_agents_meet_on_their_goals_and_targets_end_the_search_early() {
        // A goal behind a goal: agent 0 already stands on the corridor's outer goal, agent
        // 1's goal is the inner end. Without vanishing both must be on their goals at once.
        let grid = parse_ascii("....\n@@.@\n@@.@").unwrap();
        let d = grid.dims();
        let c = |r, col| d.idx(crate::grid::Cell::new(r, col));
        let (starts, goals) = (vec![c(1, 2), c(0, 0)], vec![c(1, 2), c(2, 2)]);
        let fresh = || {
            let pibt = Pibt::new(&grid, &goals, 1).with_cycles(false);
            let search = Search::new(
                &grid,
                &starts,
                &goals,
                false,
                &pibt,
                LacamLimits::default(),
                1,
            );
            (pibt, search)
        };
        let (mut pibt, search) = fresh();
        let mut search = search.with_shortcuts();
        let Status::Solved(path) = search.run(&grid, &mut pibt, usize::MAX, || true) else {
            panic!("solvable");
        };
        assert_eq!(path.last().unwrap(), &goals);
        assert!(
            path.iter().any(|cfg| cfg[0] != goals[0]),
            "agent 0 stepped aside"
        );
        // Only agent 1 within 2 moves of its goal: done long before both are home.
        let (mut pibt, search) = fresh();
        let mut search = search.with_targets(vec![None, Some(2)]);
        let Status::Solved(short) = search.run(&grid, &mut pibt, usize::MAX, || true) else {
            panic!("solvable");
        };
        assert!(short.len() < path.len());
        assert!(pibt.distance(1, short.last().unwrap()[1]) <= 2);
        // A bound of one expansion at a time: the search says it is still running.
        let (mut pibt, mut search) = fresh();
        assert_eq!(search.run(&grid, &mut pibt, 1, || true), Status::Running);
    }
}
