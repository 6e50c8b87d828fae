//! The League of Robot Runners' 2023 validity rule for a joint action, as the Start-Kit
//! checks it (`ActionModelWithRotate::is_valid`, `src/ActionModel.cpp`, tag
//! `2023-archive`), so that a LoRR run is scored by the competition's rule and not by our
//! simulator's gentler collision systems.
//!
//! Robots are checked in index order and the first problem stops the check: a move off
//! the map, across a row's end or into an obstacle is an `unallowed move`; a robot ending
//! where an earlier robot ends is a `vertex conflict`; a robot crossing an earlier robot's
//! edge the other way is an `edge conflict` (a swap). Following and cycles are allowed.
//! An invalid joint action is not carried out: the Start-Kit makes every robot wait for
//! that step (`BaseSystem::move`). The rule reads robots' next cells only, so the rotating
//! motion model can feed it the cells its actions lead to.

use crate::grid::{Action, Dims, Grid, Passability};
use std::collections::HashMap;

/// The first problem of a joint action, as the Start-Kit writes it in its `errors`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct LorrFault {
    /// `unallowed move`, `vertex conflict` or `edge conflict`.
    pub message: &'static str,
    pub agent: usize,
    /// The other robot of a conflict (`-1` in the Start-Kit's output when none).
    pub other: Option<usize>,
}

/// The cell each robot's grid move leads to; a move off the map leads nowhere (`None`).
pub fn grid_targets(dims: Dims, pos: &[u32], actions: &[Action]) -> Vec<Option<u32>> {
    pos.iter()
        .zip(actions)
        .map(|(&p, &a)| dims.step(p, a))
        .collect()
}

/// Whether robots at `pos` may end at `next` in one step (module docs); `None` when they
/// may.
pub fn judge(grid: &Grid, pos: &[u32], next: &[Option<u32>]) -> Option<LorrFault> {
    let dims = grid.dims();
    let mut vertex: HashMap<u32, usize> = HashMap::with_capacity(pos.len());
    let mut edge: HashMap<(u32, u32), usize> = HashMap::with_capacity(pos.len());
    for (i, (&p, &n)) in pos.iter().zip(next).enumerate() {
        let fault = |message, other| {
            Some(LorrFault {
                message,
                agent: i,
                other,
            })
        };
        let Some(n) = n.filter(|&n| adjacent(dims, p, n) && !grid.is_blocked(n)) else {
            return fault("unallowed move", None);
        };
        if let Some(&j) = vertex.get(&n) {
            return fault("vertex conflict", Some(j));
        }
        if let Some(&j) = edge.get(&(p, n)) {
            return fault("edge conflict", Some(j));
        }
        vertex.insert(n, i);
        edge.insert((n, p), i);
    }
    None
}

/// The same cell or a 4-neighbour (the Start-Kit's Manhattan test on row and column).
fn adjacent(dims: Dims, a: u32, b: u32) -> bool {
    let (a, b) = (dims.cell(a), dims.cell(b));
    a.row.abs_diff(b.row) + a.col.abs_diff(b.col) <= 1
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grid::Action::*;

    fn check(map: &str, pos: &[u32], acts: &[Action]) -> Option<LorrFault> {
        let g = crate::maps::parse_ascii(map).unwrap();
        judge(&g, pos, &grid_targets(g.dims(), pos, acts))
    }

    #[test]
    fn following_and_cycles_pass() {
        // A train to the right, and a 2x2 cycle.
        assert_eq!(check("....\n", &[0, 1, 2], &[Right, Right, Right]), None);
        assert_eq!(
            check("..\n..\n", &[0, 1, 3, 2], &[Right, Down, Left, Up]),
            None
        );
    }

    #[test]
    fn conflicts_and_bad_moves_are_named() {
        let f = check("...\n", &[0, 2], &[Right, Left]).unwrap();
        assert_eq!(
            (f.message, f.agent, f.other),
            ("vertex conflict", 1, Some(0))
        );
        let f = check("..\n", &[0, 1], &[Right, Left]).unwrap();
        assert_eq!((f.message, f.agent, f.other), ("edge conflict", 1, Some(0)));
        let f = check(".@\n", &[0], &[Right]).unwrap();
        assert_eq!((f.message, f.other), ("unallowed move", None));
        let f = check("..\n", &[1], &[Right]).unwrap();
        assert_eq!(f.message, "unallowed move", "off the map");
    }
}
