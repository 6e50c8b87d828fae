//! The inheritance's tests: pushes, retries, index-order execution, cycles and swaps.

use super::*;
use crate::sim::CollisionSystem;
use std::collections::HashSet;

#[test]
fn the_occupant_steps_aside_instead_of_a_deadlock() {
    // A corridor with a side pocket at (0, 2): agent 0 at (1, 1) wants (1, 2), where
    // agent 1 stands wanting to stay. With inheritance agent 1 moves out of the way.
    let d = Dims {
        width: 4,
        height: 2,
    };
    let pos = [Cell::new(1, 1), Cell::new(1, 2)];
    let ranked = vec![
        vec![Cell::new(1, 2), Cell::new(1, 1)],
        vec![Cell::new(1, 2), Cell::new(0, 2), Cell::new(1, 3)],
    ];
    let mut inh = Inheritance::default();
    let goals = [Cell::new(1, 3), Cell::new(1, 2)];
    // Agent 0 has had its goal longer, so it decides first.
    let step = |inh: &mut Inheritance, goals: &[Cell]| {
        inh.resolve(d, &pos, goals, &[true, true], &ranked, &[u32::MAX; 2], None)
    };
    step(&mut inh, &[Cell::new(0, 0), goals[1]]);
    step(&mut inh, &goals);
    inh.age[0] = 5;
    let (a, over) = step(&mut inh, &goals);
    assert_eq!(a[0], Action::Right);
    assert_ne!(a[1], Action::Wait);
    assert_eq!(over, vec![false, true]);
}

#[test]
fn a_refused_move_is_retried_first() {
    // Agent 0 follows agent 1 along a row; a one-at-a-time executor refuses agent 0's
    // move (agent 1 had not left yet). At the next step agent 0 ranks a move down
    // first, but the push it was part of completes: it moves into the freed cell.
    let d = Dims {
        width: 4,
        height: 2,
    };
    let goals = [Cell::new(0, 3), Cell::new(0, 3)];
    let ranked = vec![
        vec![Cell::new(0, 1), Cell::new(0, 0)],
        vec![Cell::new(0, 2), Cell::new(0, 1)],
    ];
    let far = [u32::MAX; 2];
    let run = |retry: bool| {
        let mut inh = Inheritance::new(false);
        inh.retry = retry;
        let pos = [Cell::new(0, 0), Cell::new(0, 1)];
        let (a, _) = inh.resolve(d, &pos, &goals, &[true, true], &ranked, &far, None);
        assert_eq!(a, vec![Action::Right, Action::Right]);
        // The executor refused agent 0 and moved agent 1.
        let pos = [Cell::new(0, 0), Cell::new(0, 2)];
        let ranked = vec![
            vec![Cell::new(1, 0), Cell::new(0, 1), Cell::new(0, 0)],
            vec![Cell::new(0, 3), Cell::new(0, 2)],
        ];
        inh.resolve(d, &pos, &goals, &[true, true], &ranked, &far, None)
            .0[0]
    };
    assert_eq!(run(true), Action::Right);
    assert_eq!(run(false), Action::Down);
}

/// Distances on a known grid, for tests.
struct GridTerrain {
    grid: crate::grid::Grid,
    dist: Vec<Vec<u32>>,
}

impl Terrain for GridTerrain {
    fn blocked(&self, _agent: usize, cell: u32) -> bool {
        crate::grid::Passability::is_blocked(&self.grid, cell)
    }
    fn distance(&self, agent: usize, cell: u32) -> u32 {
        self.dist[agent][cell as usize]
    }
}

/// Runs agents that rank their options by distance to the goal, ties in random order
/// (as the hybrid ranks), and leave the map on arrival; returns how many arrived
/// within `steps`.
fn corridor_run(swap: bool, steps: usize) -> usize {
    // A dead-end corridor off a junction at (1, 0). Agent 0 is one step from its goal
    // at the far end, where agent 1 stands, which must come out past agent 0.
    let grid = crate::maps::parse_ascii(".@@@\n....\n.@@@").unwrap();
    let d = grid.dims();
    let goals = [Cell::new(1, 3), Cell::new(0, 0)];
    let dist: Vec<Vec<u32>> = goals
        .iter()
        .map(|g| crate::distance::bfs(&grid, d.idx(*g)))
        .collect();
    let terrain = GridTerrain { grid, dist };
    let mut inh = Inheritance::new(true);
    inh.vanish = true;
    inh.reshuffle = false;
    inh.swap = swap;
    let mut pos = [Cell::new(1, 2), Cell::new(1, 3)];
    let mut active = [true, true];
    use rand::seq::SliceRandom;
    use rand::SeedableRng;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    for _ in 0..steps {
        let ranked: Vec<Vec<Cell>> = (0..2)
            .map(|i| {
                let here = d.idx(pos[i]);
                let mut o: Vec<u32> = std::iter::once(here)
                    .chain(d.neighbors(here))
                    .filter(|&c| !terrain.blocked(i, c))
                    .collect();
                o.shuffle(&mut rng);
                o.sort_by_key(|&c| terrain.distance(i, c));
                o.into_iter().map(|c| d.cell(c)).collect()
            })
            .collect();
        let dist: Vec<u32> = (0..2).map(|i| terrain.distance(i, d.idx(pos[i]))).collect();
        let (a, _) = inh.resolve(d, &pos, &goals, &active, &ranked, &dist, Some(&terrain));
        for i in 0..2 {
            if active[i] {
                pos[i] = d.cell(d.step(d.idx(pos[i]), a[i]).unwrap());
            }
        }
        assert!(
            !(active[0] && active[1] && pos[0] == pos[1]),
            "vertex conflict"
        );
        for i in 0..2 {
            active[i] &= pos[i] != goals[i];
        }
    }
    active.iter().filter(|a| !**a).count()
}

#[test]
fn the_swap_lets_an_agent_out_of_a_dead_end() {
    assert_eq!(corridor_run(false, 30), 0, "without the swap: a deadlock");
    assert_eq!(corridor_run(true, 30), 2, "with the swap both arrive");
}

/// Two agents in a row heading right, the leader (index 1) ahead of the follower
/// (index 0): an executor that moves agents in index order would refuse the follower,
/// so it is told to wait while the leader moves, and it moves at the next step.
#[test]
fn under_index_order_a_follower_behind_a_later_robot_waits_one_step() {
    let d = Dims {
        width: 4,
        height: 1,
    };
    let goals = [Cell::new(0, 2), Cell::new(0, 3)];
    let far = [u32::MAX; 2];
    let mut inh = Inheritance::new(false);
    inh.index_order = true;
    let pos = [Cell::new(0, 0), Cell::new(0, 1)];
    let ranked = vec![
        vec![Cell::new(0, 1), Cell::new(0, 0)],
        vec![Cell::new(0, 2), Cell::new(0, 1), Cell::new(0, 0)],
    ];
    let (a, _) = inh.resolve(d, &pos, &goals, &[true, true], &ranked, &far, None);
    assert_eq!(a, vec![Action::Wait, Action::Right]);
    let pos = [Cell::new(0, 0), Cell::new(0, 2)];
    let ranked = vec![
        vec![Cell::new(0, 1), Cell::new(0, 0)],
        vec![Cell::new(0, 3), Cell::new(0, 2), Cell::new(0, 1)],
    ];
    let (a, _) = inh.resolve(d, &pos, &goals, &[true, true], &ranked, &far, None);
    assert_eq!(a, vec![Action::Right, Action::Right]);
}

/// Under index order the cell a later robot leaves goes to a robot that may follow it
/// in this step: agent 1 leaves (1, 1) to the right; agent 0 (left of it, before agent 2
/// in the priority order) could enter only at the next step, agent 2 (above) now.
#[test]
fn under_index_order_a_later_robot_s_cell_goes_to_one_that_can_follow_it() {
    let d = Dims {
        width: 3,
        height: 2,
    };
    let goals = [Cell::new(1, 2); 3];
    let far = [u32::MAX; 3];
    let pos = [Cell::new(1, 0), Cell::new(1, 1), Cell::new(0, 1)];
    let mut inh = Inheritance::new(false);
    inh.index_order = true;
    inh.knows_order = true;
    // A step of waits, then the priority order 1, 0, 2.
    let stay: Vec<Vec<Cell>> = pos.iter().map(|&p| vec![p]).collect();
    inh.resolve(d, &pos, &goals, &[true; 3], &stay, &far, None);
    inh.age = vec![5, 10, 0];
    let ranked = vec![
        vec![Cell::new(1, 1), Cell::new(1, 0)],
        vec![Cell::new(1, 2), Cell::new(1, 1)],
        vec![Cell::new(1, 1), Cell::new(0, 1)],
    ];
    let (a, _) = inh.resolve(d, &pos, &goals, &[true; 3], &ranked, &far, None);
    assert_eq!(a, vec![Action::Wait, Action::Right, Action::Down]);
}

/// A robot of high priority whose way is held by a later robot that wants to stay
/// still pushes it aside under index order (refusing to plan into a later robot's
/// cell, the old rule, left both standing for good).
#[test]
fn under_index_order_a_later_robot_in_the_way_is_still_pushed_aside() {
    let d = Dims {
        width: 3,
        height: 2,
    };
    // Agent 0 at (0, 0) wants (0, 1), where agent 1 (its goal reached) stands; (1, 1)
    // is a pocket below it.
    let goals = [Cell::new(0, 2), Cell::new(0, 1)];
    let far = [u32::MAX; 2];
    let mut inh = Inheritance::new(false);
    inh.index_order = true;
    let mut pos = [Cell::new(0, 0), Cell::new(0, 1)];
    let mut moved = false;
    for _ in 0..3 {
        let ranked = vec![
            if pos[0] == Cell::new(0, 0) {
                vec![Cell::new(0, 1), Cell::new(0, 0)]
            } else {
                vec![Cell::new(0, 2), pos[0]]
            },
            vec![pos[1], Cell::new(1, 1), Cell::new(0, 1)],
        ];
        let (a, _) = inh.resolve(d, &pos, &goals, &[true, true], &ranked, &far, None);
        for i in 0..2 {
            pos[i] = d.cell(d.step(d.idx(pos[i]), a[i]).unwrap());
        }
        assert_ne!(pos[0], pos[1]);
        moved |= pos[0] == Cell::new(0, 1);
    }
    assert!(moved, "agent 0 never got past: {pos:?}");
}

/// Up to `max - 1` agents (at least 2) on distinct random cells of `d`, each ranking
/// its own cell and its neighbours in random order.
fn random_fleet(
    rng: &mut rand_chacha::ChaCha8Rng,
    d: Dims,
    max: usize,
) -> (Vec<Cell>, Vec<Vec<Cell>>) {
    use rand::seq::SliceRandom;
    use rand::Rng;
    let mut cells: Vec<u32> = (0..d.len() as u32).collect();
    cells.shuffle(rng);
    let n = rng.random_range(2..max);
    let pos: Vec<Cell> = cells[..n].iter().map(|&c| d.cell(c)).collect();
    let ranked = pos
        .iter()
        .map(|&p| {
            let i = d.idx(p);
            let mut o: Vec<Cell> = std::iter::once(i)
                .chain(d.neighbors(i))
                .map(|c| d.cell(c))
                .collect();
            o.shuffle(rng);
            o
        })
        .collect();
    (pos, ranked)
}

/// Under index order, whatever the rankings, an executor that moves agents one at a
/// time in index order carries out every announced move (none is refused).
#[test]
fn under_index_order_every_announced_move_is_carried_out() {
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
    let d = Dims {
        width: 6,
        height: 6,
    };
    let mut inh = Inheritance::new(false);
    inh.index_order = true;
    let mut resolver = crate::sim::Resolver::new(d.len());
    let mut executed_moves = 0;
    for _ in 0..300 {
        let (pos, ranked) = random_fleet(&mut rng, d, 30);
        let n = pos.len();
        let goals: Vec<Cell> = (0..n).map(|_| d.cell(rng.random_range(0..36))).collect();
        let active = vec![true; n];
        let far = vec![u32::MAX; n];
        let (a, _) = inh.resolve(d, &pos, &goals, &active, &ranked, &far, None);
        let from: Vec<u32> = pos.iter().map(|&p| d.idx(p)).collect();
        let want: Vec<u32> = (0..n).map(|i| d.step(from[i], a[i]).unwrap()).collect();
        let agents: Vec<u32> = (0..n as u32).collect();
        let mut out = vec![0; n];
        resolver.resolve(CollisionSystem::Priority, &agents, &from, &want, &mut out);
        assert_eq!(out, want, "a move the index order refuses was announced");
        executed_moves += (0..n).filter(|&i| want[i] != from[i]).count();
    }
    assert!(executed_moves > 1000, "only {executed_moves} moves");
}

#[test]
fn random_rankings_give_safe_joint_actions() {
    use rand::SeedableRng;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    let d = Dims {
        width: 6,
        height: 6,
    };
    let mut inh = Inheritance::default();
    for _ in 0..300 {
        let (pos, ranked) = random_fleet(&mut rng, d, 24);
        let n = pos.len();
        let (a, _) = inh.resolve(
            d,
            &pos,
            &pos,
            &vec![true; n],
            &ranked,
            &vec![u32::MAX; n],
            None,
        );
        let next: Vec<u32> = (0..n)
            .map(|i| d.step(d.idx(pos[i]), a[i]).unwrap())
            .collect();
        assert_eq!(
            next.iter().collect::<HashSet<_>>().len(),
            n,
            "vertex conflict"
        );
        for i in 0..n {
            assert!(
                ranked[i].contains(&d.cell(next[i])) || next[i] == d.idx(pos[i]),
                "only ranked options"
            );
            for j in 0..n {
                assert!(
                    i == j || !(next[i] == d.idx(pos[j]) && next[j] == d.idx(pos[i])),
                    "swap"
                );
            }
        }
    }
}
