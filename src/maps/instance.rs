//! Instances: a map plus a start and a goal per agent, placed the way POGEMA does.

use super::error::MapError;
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
    pub fn random(size: u32, density: f64, agents: usize, seed: u64) -> Result<Instance, MapError> {
        let grid = super::generate::random_grid(size, size, density, seed)?;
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

    /// Checks that starts and goals are free and in bounds, that starts are pairwise
    /// distinct and that each goal is reachable from its start on the true map. Goals may
    /// be shared (a station several robots deliver to: `docs/shared-goals.md`).
    pub fn validate(&self) -> Result<(), MapError> {
        match self.problem() {
            None => Ok(()),
            Some((Some(i), m)) => Err(MapError::whole(format!("agent {i}: {m}"))),
            Some((None, m)) => Err(MapError::whole(m)),
        }
    }

    /// The first thing [`Instance::validate`] refuses: the agent it concerns (when one
    /// does) and what is wrong with it.
    pub fn problem(&self) -> Option<(Option<usize>, String)> {
        if self.starts.len() != self.goals.len() {
            return Some((
                None,
                format!(
                    "{} starts but {} goals",
                    self.starts.len(),
                    self.goals.len()
                ),
            ));
        }
        let labels = self.grid.components();
        let mut seen_s = std::collections::HashSet::new();
        for (i, (&s, &g)) in self.starts.iter().zip(&self.goals).enumerate() {
            for (what, c) in [("start", s), ("goal", g)] {
                if !self.grid.contains(c) {
                    return Some((Some(i), format!("{what} {c} is outside the map")));
                }
                if self.grid.blocked_at(c) {
                    return Some((Some(i), format!("{what} {c} is a blocked cell")));
                }
            }
            if !seen_s.insert(s) {
                return Some((Some(i), format!("start {s} is another agent's start")));
            }
            if labels[self.grid.idx(s) as usize] != labels[self.grid.idx(g) as usize] {
                return Some((
                    Some(i),
                    format!("goal {g} cannot be reached from start {s}"),
                ));
            }
        }
        None
    }
}

/// Places `n` agents on `grid`: starts distinct free cells, goals distinct free cells, each
/// goal different from its own start, and all of them inside one 4-connected component (the
/// largest; ties go to the one whose first cell comes first in row-major order).
///
/// POGEMA draws each agent's pair inside *its own* component, so two agents can share a
/// dead-end pocket where they must pass each other: such an instance cannot be solved by
/// anyone, and SR measures luck. One component for the whole fleet removes those traps
/// (a corridor of the big component still needs agents to give way, which is the point).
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
pub fn place_agents(grid: &Grid, n: usize, seed: u64) -> Result<(Vec<Cell>, Vec<Cell>), MapError> {
    let labels = grid.components();
    let mut sizes: Vec<usize> = Vec::new();
    for l in labels.iter().filter(|l| **l != UNREACHABLE) {
        let l = *l as usize;
        if sizes.len() <= l {
            sizes.resize(l + 1, 0);
        }
        sizes[l] += 1;
    }
    // The largest component; `max_by_key` keeps the last maximum, so scan in reverse.
    let Some(big) = (0..sizes.len()).rev().max_by_key(|&l| sizes[l]) else {
        return Err(MapError::whole(
            "cannot place agents: the map has no free cell",
        ));
    };
    let cells: Vec<u32> = (0..grid.len() as u32)
        .filter(|&i| labels[i as usize] == big as u32)
        .collect();
    if n > 0 && (cells.len() < 2 || n > cells.len()) {
        return Err(MapError::whole(format!(
            "cannot place {n} agents: the largest connected area has {} free cells, and each agent needs a distinct start and a distinct goal",
            cells.len()
        )));
    }
    let mut used_start = vec![false; grid.len()];
    let mut used_goal = vec![false; grid.len()];
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x9e37_79b9_7f4a_7c15);
    let mut starts = Vec::with_capacity(n);
    let mut goals = Vec::with_capacity(n);
    for agent in 0..n {
        let s = loop {
            let s = cells[rng.random_range(0..cells.len())];
            if !used_start[s as usize] {
                break s;
            }
        };
        // With every start distinct and n <= |cells|, a goal != s that no one took exists
        // unless all other cells are goals already.
        let free_goals = cells.len() - agent - usize::from(!used_goal[s as usize]);
        if free_goals == 0 {
            return Err(MapError::whole(format!(
                "cannot place agent {agent}: no free goal cell left in the connected area"
            )));
        }
        let g = loop {
            let g = cells[rng.random_range(0..cells.len())];
            if g != s && !used_goal[g as usize] {
                break g;
            }
        };
        used_start[s as usize] = true;
        used_goal[g as usize] = true;
        starts.push(grid.cell(s));
        goals.push(grid.cell(g));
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
    fn one_component_for_the_whole_fleet() {
        for seed in 0..20 {
            let inst = Instance::random(40, 0.3, 128, seed).unwrap();
            let labels = inst.grid.components();
            let l = labels[inst.grid.idx(inst.starts[0]) as usize];
            assert!(inst
                .starts
                .iter()
                .chain(&inst.goals)
                .all(|c| labels[inst.grid.idx(*c) as usize] == l));
        }
    }

    #[test]
    fn overfull_maps_are_refused() {
        let g = crate::maps::ascii::parse_ascii("..@\n@@@\n").unwrap();
        assert!(place_agents(&g, 1, 0).is_ok());
        let e = place_agents(&g, 3, 0).unwrap_err();
        assert!(e.to_string().contains("has 2 free cells"), "{e}");
        assert!(place_agents(&crate::maps::ascii::parse_ascii("@@\n").unwrap(), 1, 0).is_err());
    }
}
