//! D* Lite's tests, among them the property test against A* on random maps and changes.

use super::*;
use crate::grid::{Cell, Grid};
use crate::maps::random_grid;
use crate::planners::AStar;
use proptest::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Checks D* Lite's cost and path against a fresh A* on the same map.
fn check(p: &mut DStarLite, map: &Grid, astar: &mut AStar) -> Option<u32> {
    let got = p.compute(map);
    let want = astar.cost_only(map, p.start(), p.goal());
    assert_eq!(got, want, "D* Lite cost differs from A*");
    if let Some(c) = got {
        let path = p.path(map, 10_000);
        assert_eq!(path.len() as u32, c + 1, "path length matches cost");
        assert_eq!(*path.last().unwrap(), p.goal());
        for w in path.windows(2) {
            assert_eq!(map.dims().manhattan(w[0], w[1]), 1);
            assert!(!map.is_blocked(w[1]));
        }
    }
    got
}

/// A random map and agent; `near` puts the goal within that many moves (as the crow
/// flies) of the start, so that the search stays in a few tiles and most changes fall
/// far from it (where [`DStarLite::notify_changed`] skips them).
fn run_episode(seed: u64, ops: usize, side: u32, near: Option<u32>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let density = rng.random_range(0.0..0.35);
    let mut map = random_grid(side, side, density, seed).unwrap();
    let d = map.dims();
    let free: Vec<u32> = (0..d.len() as u32)
        .filter(|&i| !map.is_blocked(i))
        .collect();
    if free.len() < 2 {
        return;
    }
    let start = free[rng.random_range(0..free.len())];
    let close: Vec<u32> = match near {
        Some(r) => free
            .iter()
            .copied()
            .filter(|&c| d.manhattan(start, c) <= r)
            .collect(),
        None => free.clone(),
    };
    let goal = close[rng.random_range(0..close.len())];
    let mut p = DStarLite::new(d, start, goal);
    let mut astar = AStar::default();
    check(&mut p, &map, &mut astar);
    for _ in 0..ops {
        if rng.random_bool(0.5) {
            // Move one step along the plan (or anywhere free when there is none).
            if let Some(n) = p.next_step(&map) {
                p.move_to(n);
            }
        }
        let k = rng.random_range(1..6);
        let mut changed = Vec::new();
        for _ in 0..k {
            let c = rng.random_range(0..d.len() as u32);
            if c == p.start() {
                continue;
            }
            let b = !map.is_blocked(c);
            map.set_blocked(c, b);
            changed.push(c);
        }
        p.notify_changed(&map, &changed);
        check(&mut p, &map, &mut astar);
    }
}

#[test]
fn replans_on_the_doc_example_and_unblocks() {
    let mut map = crate::maps::parse_ascii(".@.\n.@.\n...\n").unwrap();
    let d = map.dims();
    let mut p = DStarLite::new(d, 0, 2);
    assert_eq!(p.compute(&map), Some(6));
    map.set_blocked(1, false);
    p.notify_changed(&map, &[1]);
    assert_eq!(p.compute(&map), Some(2));
    map.set_blocked(7, true);
    map.set_blocked(1, true);
    p.notify_changed(&map, &[7, 1]);
    assert_eq!(p.compute(&map), None);
}

#[test]
fn incremental_repair_expands_less_than_the_first_search() {
    let mut map = random_grid(128, 128, 0.2, 4).unwrap();
    let d = map.dims();
    // The first and last cell of the component of the first free cell of the middle row.
    let labels = map.components();
    let centre = *labels[d.len() / 2..]
        .iter()
        .find(|l| **l != crate::grid::UNREACHABLE)
        .unwrap();
    let s = labels.iter().position(|l| *l == centre).unwrap() as u32;
    let g = labels.iter().rposition(|l| *l == centre).unwrap() as u32;
    let mut p = DStarLite::new(d, s, g);
    p.compute(&map).unwrap();
    let first = p.expansions();
    let path = p.path(&map, 100_000);
    let wall = path[path.len() / 2];
    map.set_blocked(wall, true);
    p.notify_changed(&map, &[wall]);
    p.compute(&map).unwrap();
    let repair = p.expansions() - first;
    assert!(repair * 5 < first, "repair {repair} vs first {first}");
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(200))]
    #[test]
    fn matches_fresh_astar_after_random_changes_and_moves(seed in any::<u64>(), ops in 1usize..40, side in 3u32..14) {
        run_episode(seed, ops, side, None);
    }

    /// Big maps with a near goal: most changes are skipped as far from the search,
    /// the rest repaired, and the plan is still A*'s.
    #[test]
    fn matches_fresh_astar_when_most_changes_are_far(seed in any::<u64>(), ops in 1usize..40, side in 17u32..48) {
        run_episode(seed, ops, side, Some(6));
    }
}

#[test]
fn a_change_is_skipped_only_far_from_what_the_search_touched() {
    // A corridor search in the top-left corner of a 40 x 40 floor.
    let map = random_grid(40, 40, 0.0, 1).unwrap();
    let d = map.dims();
    let mut p = DStarLite::new(d, d.idx(Cell::new(1, 1)), d.idx(Cell::new(1, 4)));
    assert_eq!(p.compute(&map), Some(3));
    assert!(
        !p.store.untouched_near(d.idx(Cell::new(1, 2))),
        "on the path"
    );
    // Two moves from the tile the search wrote in (rows and columns 0-7).
    assert!(!p.store.untouched_near(d.idx(Cell::new(9, 3))));
    assert!(!p.store.untouched_near(d.idx(Cell::new(3, 9))));
    // Three moves away and beyond: no node within two moves was ever written.
    assert!(p.store.untouched_near(d.idx(Cell::new(10, 3))));
    assert!(p.store.untouched_near(d.idx(Cell::new(30, 30))));
    assert!(p.store.untouched_near(d.idx(Cell::new(39, 39))));
}
