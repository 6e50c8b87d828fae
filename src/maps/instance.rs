//! Instances: a map plus a start and a goal per agent, placed the way POGEMA does.

use crate::grid::{Cell, Grid, UNREACHABLE};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// A MAPF instance: the true map and, per agent, a start and a goal.
#[derive(Clone, Debug, PartialEq)]
pub struct Instance {
    pub grid: Grid,
    pub starts: Vec<Cell>,
    pub goals: Vec<Cell>,
}

impl Instance {
    pub fn agents(&self) -> usize {
        self.starts.len()
    }

    /// A random POGEMA-style instance: map from `(size, density, seed)`, agents placed by
    /// [`place_agents`] on the same seed.
    pub fn random(size: u32, density: f64, agents: usize, seed: u64) -> Result<Instance, String> {
        let grid = super::random_grid(size, size, density, seed)?;
        let (starts, goals) = place_agents(&grid, agents, seed)?;
        Ok(Instance {
            grid,
            starts,
            goals,
        })
    }

    /// The first `k` agents of this instance.
    pub fn truncated(&self, k: usize) -> Instance {
        Instance {
            grid: self.grid.clone(),
            starts: self.starts[..k.min(self.starts.len())].to_vec(),
            goals: self.goals[..k.min(self.goals.len())].to_vec(),
        }
    }

    /// Checks that starts and goals are free, in bounds, pairwise distinct and that each
    /// goal is reachable from its start on the true map.
    pub fn validate(&self) -> Result<(), String> {
        if self.starts.len() != self.goals.len() {
            return Err(format!(
                "{} starts but {} goals",
                self.starts.len(),
                self.goals.len()
            ));
        }
        let labels = self.grid.components();
        let mut seen_s = std::collections::HashSet::new();
        let mut seen_g = std::collections::HashSet::new();
        for (i, (&s, &g)) in self.starts.iter().zip(&self.goals).enumerate() {
            for (what, c) in [("start", s), ("goal", g)] {
                if !self.grid.contains(c) {
                    return Err(format!("agent {i}: {what} {c} is outside the map"));
                }
                if self.grid.blocked_at(c) {
                    return Err(format!("agent {i}: {what} {c} is a blocked cell"));
                }
            }
            if !seen_s.insert(s) {
                return Err(format!("agent {i}: start {s} is another agent's start"));
            }
            if !seen_g.insert(g) {
                return Err(format!("agent {i}: goal {g} is another agent's goal"));
            }
            if labels[self.grid.idx(s) as usize] != labels[self.grid.idx(g) as usize] {
                return Err(format!("agent {i}: goal {g} cannot be reached from start {s}"));
            }
        }
        Ok(())
    }
}

/// Places `n` agents on `grid` as POGEMA does: starts distinct free cells, goals distinct
/// free cells, each goal different from its own start and in the same 4-connected component,
/// so every instance is solvable when agents are ignored.
///
/// Agents are drawn one after another from one random stream, so instances are nested:
/// the first `k` agents of an `n`-agent placement are the `k`-agent placement.
///
/// ```
/// let g = chs::maps::random_grid(20, 20, 0.2, 3).unwrap();
/// let (s16, g16) = chs::maps::place_agents(&g, 16, 3).unwrap();
/// let (s8, g8) = chs::maps::place_agents(&g, 8, 3).unwrap();
/// assert_eq!(&s16[..8], &s8[..]);
/// assert_eq!(&g16[..8], &g8[..]);
/// ```
pub fn place_agents(grid: &Grid, n: usize, seed: u64) -> Result<(Vec<Cell>, Vec<Cell>), String> {
    let labels = grid.components();
    let ncomp = labels
        .iter()
        .filter(|l| **l != UNREACHABLE)
        .max()
        .map_or(0, |m| *m as usize + 1);
    let mut members: Vec<Vec<u32>> = vec![Vec::new(); ncomp];
    for (i, l) in labels.iter().enumerate() {
        if *l != UNREACHABLE {
            members[*l as usize].push(i as u32);
        }
    }
    // Cells where a start can go: free and in a component with at least two cells.
    let candidates: Vec<u32> = (0..grid.len() as u32)
        .filter(|&i| labels[i as usize] != UNREACHABLE && members[labels[i as usize] as usize].len() >= 2)
        .collect();
    let mut used_start = vec![false; grid.len()];
    let mut used_goal = vec![false; grid.len()];
    // Free goal slots left per component, to detect impossibility without endless retries.
    let mut goal_room: Vec<usize> = members.iter().map(|m| m.len()).collect();
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x9e37_79b9_7f4a_7c15);
    let mut starts = Vec::with_capacity(n);
    let mut goals = Vec::with_capacity(n);
    let mut starts_left = candidates.len();
    for agent in 0..n {
        let mut placed = false;
        for _attempt in 0..10_000 {
            if starts_left == 0 {
                break;
            }
            let s = candidates[rng.random_range(0..candidates.len())];
            if used_start[s as usize] {
                continue;
            }
            let comp = labels[s as usize] as usize;
            // Room for a goal other than s itself.
            let room = goal_room[comp] - usize::from(!used_goal[s as usize]);
            if room == 0 {
                continue;
            }
            let cells = &members[comp];
            let g = loop {
                let g = cells[rng.random_range(0..cells.len())];
                if g != s && !used_goal[g as usize] {
                    break g;
                }
            };
            used_start[s as usize] = true;
            used_goal[g as usize] = true;
            starts_left -= 1;
            goal_room[comp] -= 1;
            starts.push(grid.cell(s));
            goals.push(grid.cell(g));
            placed = true;
            break;
        }
        if !placed {
            return Err(format!(
                "cannot place agent {agent}: the map has room for only {agent} agents with distinct starts and goals"
            ));
        }
    }
    Ok((starts, goals))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn placements_are_valid_and_nested() {
        for seed in 0..20 {
            let big = Instance::random(20, 0.3, 64, seed).unwrap();
            big.validate().unwrap();
            for k in [4, 8, 16, 32] {
                let small = Instance::random(20, 0.3, k, seed).unwrap();
                assert_eq!(small, big.truncated(k));
            }
        }
    }

    #[test]
    fn overfull_maps_are_refused() {
        let g = crate::maps::parse_ascii("..@\n@@@\n").unwrap();
        assert!(place_agents(&g, 1, 0).is_ok());
        let e = place_agents(&g, 3, 0).unwrap_err();
        assert!(e.contains("room for only"), "{e}");
    }
}
