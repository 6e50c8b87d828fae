//! `chs bench-replan`'s experiment: D* Lite's incremental repair against A* from scratch
//! on the same changing map.

use super::error::BenchError;
use serde::{Deserialize, Serialize};

/// Result of [`replan_experiment`]: mean expansions per replanning call.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ReplanResult {
    pub on_path: bool,
    pub size: u32,
    pub density: f64,
    pub changes: usize,
    pub trials: usize,
    pub path_length: u32,
    pub dstar_initial_expansions: u64,
    pub dstar_mean_expansions: f64,
    pub astar_mean_expansions: f64,
    /// `astar_mean_expansions / dstar_mean_expansions`.
    pub ratio: f64,
}

/// D* Lite repair against A* from scratch, the situation D* Lite is for: an agent walks
/// towards a far goal; at each trial `changes` cells near its current path are toggled
/// (blocked or freed: what its sensors reveal ahead), keeping the goal reachable; then it
/// moves on a few steps. Counts the expansions of D* Lite's repair and of a fresh A* on
/// the same map, and checks that both find the same cost.
///
/// With `on_path`, every changed cell is a cell of the current path that becomes blocked
/// (the hardest case for the repair: the plan is always invalidated).
pub fn replan_experiment(
    size: u32,
    density: f64,
    changes: usize,
    trials: usize,
    seed: u64,
    on_path: bool,
) -> Result<ReplanResult, BenchError> {
    use crate::planners::{AStar, DStarLite};
    use rand::SeedableRng;
    let mut grid = crate::maps::random_grid(size, size, density, seed)?;
    let d = grid.dims();
    let (start, goal) = far_pair(&grid)?;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut dstar = DStarLite::new(d, start, goal);
    let mut astar = AStar::default();
    let path_length = dstar.compute(&grid).ok_or("no path")?;
    let initial = dstar.expansions();
    let (mut ds, mut as_, mut done) = (0u64, 0u64, 0usize);
    let mut pos = start;
    let mut attempts = 0;
    while done < trials && attempts < trials * 20 {
        attempts += 1;
        let path = dstar.path(&grid, usize::MAX);
        if path.len() < 3 {
            break;
        }
        let changed = pick_changes(&mut rng, d, &path, changes, on_path, pos, goal);
        toggle(&mut grid, &changed);
        let before = astar.expansions;
        let want = astar.cost_only(&grid, pos, goal);
        let astar_cost = astar.expansions - before;
        if want.is_none() {
            // Keep the goal reachable: undo and try other cells (D* Lite never saw these).
            toggle(&mut grid, &changed);
            continue;
        }
        let before = dstar.expansions();
        dstar.notify_changed(&grid, &changed);
        let cost = dstar.compute(&grid);
        ds += dstar.expansions() - before;
        as_ += astar_cost;
        if cost != want {
            return Err(BenchError::Oracle(format!(
                "D* Lite cost {cost:?} differs from A* {want:?}"
            )));
        }
        done += 1;
        // Walk a few steps along the repaired plan.
        for _ in 0..3 {
            if let Some(n) = dstar.next_step(&grid) {
                pos = n;
                dstar.move_to(n);
            }
        }
    }
    let dm = ds as f64 / done.max(1) as f64;
    let am = as_ as f64 / done.max(1) as f64;
    Ok(ReplanResult {
        on_path,
        size,
        density,
        changes,
        trials: done,
        path_length,
        dstar_initial_expansions: initial,
        dstar_mean_expansions: dm,
        astar_mean_expansions: am,
        ratio: am / dm.max(1e-9),
    })
}

/// Start: the cell of the largest component nearest the top-left corner; goal: the
/// farthest cell reachable from it.
fn far_pair(grid: &crate::grid::Grid) -> Result<(u32, u32), BenchError> {
    use crate::grid::UNREACHABLE;
    let d = grid.dims();
    let labels = grid.components();
    let mut counts = std::collections::HashMap::new();
    for l in labels.iter().filter(|l| **l != UNREACHABLE) {
        *counts.entry(*l).or_insert(0usize) += 1;
    }
    let big = counts
        .into_iter()
        .max_by_key(|&(l, n)| (n, std::cmp::Reverse(l)))
        .ok_or("the map has no free cell")?
        .0;
    let start = (0..d.len() as u32)
        .filter(|&i| labels[i as usize] == big)
        .min_by_key(|&i| d.cell(i).row + d.cell(i).col)
        .ok_or("the map has no free cell")?;
    let dist = crate::distance::bfs(grid, start);
    let goal = (0..d.len() as u32)
        .filter(|&i| dist[i as usize] != UNREACHABLE)
        .max_by_key(|&i| dist[i as usize])
        .ok_or("no goal")?;
    Ok((start, goal))
}

/// `changes` distinct cells to toggle near the current `path` (on it with `on_path`),
/// never the agent's cell nor its goal.
fn pick_changes(
    rng: &mut impl rand::Rng,
    d: crate::grid::Dims,
    path: &[u32],
    changes: usize,
    on_path: bool,
    pos: u32,
    goal: u32,
) -> Vec<u32> {
    let mut changed = Vec::new();
    while changed.len() < changes {
        let p = d.cell(path[rng.random_range(1..path.len())]);
        let spread = if on_path { 0 } else { 2 };
        let r = (p.row as i64 + rng.random_range(-spread..=spread)).clamp(0, d.height as i64 - 1)
            as u32;
        let c =
            (p.col as i64 + rng.random_range(-spread..=spread)).clamp(0, d.width as i64 - 1) as u32;
        let cell = d.idx(crate::grid::Cell::new(r, c));
        if cell != pos && cell != goal && !changed.contains(&cell) {
            changed.push(cell);
        }
    }
    changed
}

/// Blocks the free cells of `changed` and frees the blocked ones.
fn toggle(grid: &mut crate::grid::Grid, changed: &[u32]) {
    use crate::grid::Passability;
    for &c in changed {
        let b = grid.is_blocked(c);
        grid.set_blocked(c, !b);
    }
}
