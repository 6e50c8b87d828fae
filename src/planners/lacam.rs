//! LaCAM (Okumura, AAAI 2023): a complete search over joint configurations that uses PIBT
//! as its successor generator. Full-information and centralised, like PIBT, but it does not
//! get stuck where PIBT livelocks (two agents that must pass in a dead-end corridor).
//!
//! Agents that reach their goal leave (POGEMA's `finish`), so a configuration marks them
//! [`GONE`] and the goal is the configuration where everyone is gone.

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
    tree: VecDeque<LowNode>,
}

/// Search limits.
#[derive(Clone, Copy, Debug)]
pub struct LacamLimits {
    /// Give up after this many distinct configurations.
    pub max_nodes: usize,
}

impl Default for LacamLimits {
    fn default() -> Self {
        LacamLimits { max_nodes: 200_000 }
    }
}

/// Solves the instance from `starts` to `goals` on `grid`. Returns the configurations from
/// the start to the all-gone one (each a cell per agent, or [`GONE`]), or `None` when the
/// limits were reached first.
pub fn solve(
    grid: &Grid,
    starts: &[u32],
    goals: &[u32],
    pibt: &mut Pibt,
    limits: LacamLimits,
    seed: u64,
) -> Option<Vec<Vec<u32>>> {
    let n = starts.len();
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x1aca);
    let normalise = |c: &mut Vec<u32>| {
        for i in 0..n {
            if c[i] != GONE && c[i] == goals[i] {
                c[i] = GONE;
            }
        }
    };
    let mut start = starts.to_vec();
    normalise(&mut start);
    let mut nodes: Vec<HighNode> = Vec::new();
    let mut explored: HashMap<Vec<u32>, usize> = HashMap::new();
    let make =
        |config: Vec<u32>, parent: Option<usize>, prev: Option<&[f64]>, pibt: &Pibt| -> HighNode {
            let priority: Vec<f64> = (0..n)
                .map(|i| {
                    if config[i] == GONE {
                        0.0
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
                config,
                parent,
                priority,
                order,
                tree,
            }
        };
    nodes.push(make(start.clone(), None, None, pibt));
    explored.insert(start, 0);
    let mut open = vec![0usize];
    let mut live = vec![false; n];
    let mut from = vec![0u32; n];
    while let Some(&top) = open.last() {
        if nodes[top].config.iter().all(|&c| c == GONE) {
            let mut path = Vec::new();
            let mut k = Some(top);
            while let Some(i) = k {
                path.push(nodes[i].config.clone());
                k = nodes[i].parent;
            }
            path.reverse();
            return Some(path);
        }
        if nodes.len() >= limits.max_nodes {
            return None;
        }
        let Some(low) = nodes[top].tree.pop_front() else {
            open.pop();
            continue;
        };
        // Low level: the next agent in order gets each of its possible cells as a constraint.
        let depth = low.constraints.len();
        if depth < nodes[top].order.len() {
            let i = nodes[top].order[depth];
            let here = nodes[top].config[i];
            let mut cands: Vec<u32> = std::iter::once(here)
                .chain(
                    grid.dims()
                        .neighbors(here)
                        .into_iter()
                        .filter(|&v| !grid.is_blocked(v)),
                )
                .collect();
            cands.shuffle(&mut rng);
            for v in cands {
                let mut c = low.constraints.clone();
                c.push((i, v));
                nodes[top].tree.push_back(LowNode { constraints: c });
            }
        }
        for i in 0..n {
            live[i] = nodes[top].config[i] != GONE;
            from[i] = if live[i] { nodes[top].config[i] } else { 0 };
        }
        let order = nodes[top].order.clone();
        let Some(mut next) = pibt.generate(grid, &from, &live, &order, &low.constraints) else {
            continue;
        };
        for i in 0..n {
            if !live[i] {
                next[i] = GONE;
            }
        }
        normalise(&mut next);
        if let Some(&id) = explored.get(&next) {
            open.push(id);
            continue;
        }
        let id = nodes.len();
        let node = make(next.clone(), Some(top), Some(&nodes[top].priority), pibt);
        nodes.push(node);
        explored.insert(next, id);
        open.push(id);
    }
    None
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
}
