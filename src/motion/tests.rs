//! The rotation model's rules, and [`realize`]'s promise: the commands of a conflict-free
//! joint move are conflict-free, and drive only robots that face their move.

use super::*;
use proptest::prelude::*;

#[test]
fn turns_and_lorr_orientations() {
    for h in Heading::ALL {
        assert_eq!(h.cw().ccw(), h);
        assert_eq!(h.cw().cw().cw().cw(), h);
        assert_eq!(h.turns_to(h), 0);
        assert_eq!(h.turns_to(h.cw()), 1);
        assert_eq!(h.turns_to(h.ccw()), 1);
        assert_eq!(h.turns_to(h.cw().cw()), 2);
        assert_eq!(Heading::from_lorr_index(h.lorr_index()), Some(h));
        assert_eq!(Heading::of(h.forward()), Some(h));
    }
    // LoRR: 0 east, clockwise (CR) to 1 south.
    assert_eq!(Heading::from_lorr_index(0), Some(Heading::East));
    assert_eq!(Heading::East.after(Command::TurnCw), Heading::South);
    assert_eq!(Heading::from_lorr_index(4), None);
}

#[test]
fn toward_drives_ahead_and_turns_the_short_way() {
    let n = Heading::North;
    assert_eq!(toward(n, Action::Up), Command::Forward);
    assert_eq!(toward(n, Action::Right), Command::TurnCw);
    assert_eq!(toward(n, Action::Left), Command::TurnCcw);
    assert_eq!(toward(n, Action::Down), Command::TurnCw);
    assert_eq!(toward(n, Action::Wait), Command::Wait);
    assert_eq!(turns_for(n, Action::Down), 2);
    assert_eq!(turns_for(n, Action::Wait), 0);
}

#[test]
fn a_robot_that_turns_holds_up_the_train_behind_it() {
    // Three robots in a row, all moving right; the front one faces north.
    let dims = Dims {
        width: 5,
        height: 1,
    };
    let pos = [Cell::new(0, 0), Cell::new(0, 1), Cell::new(0, 2)];
    let heads = [Heading::East, Heading::East, Heading::North];
    let mut acts = [Action::Right; 3];
    let cmds = realize(dims, &pos, &[true; 3], &heads, &mut acts, &[]);
    assert_eq!(cmds, [Command::Wait, Command::Wait, Command::TurnCw]);
    assert_eq!(acts, [Action::Wait; 3]);
    // Facing the way they go, all three drive.
    let mut acts = [Action::Right; 3];
    let cmds = realize(dims, &pos, &[true; 3], &[Heading::East; 3], &mut acts, &[]);
    assert_eq!(cmds, [Command::Forward; 3]);
    assert_eq!(acts, [Action::Right; 3]);
}

/// Whether the joint move leaves every robot in its own cell, swaps none, and enters only
/// cells that are free or left in the same step.
fn conflict_free(dims: Dims, pos: &[Cell], acts: &[Action]) -> bool {
    let from: Vec<u32> = pos.iter().map(|&c| dims.idx(c)).collect();
    let Some(to) = from
        .iter()
        .zip(acts)
        .map(|(&f, &a)| dims.step(f, a))
        .collect::<Option<Vec<u32>>>()
    else {
        return false;
    };
    let n = pos.len();
    (0..n).all(|i| {
        (0..n).all(|j| {
            i == j
                || (to[i] != to[j]
                    && !(to[i] == from[j] && to[j] == from[i])
                    && !(to[i] == from[j] && to[j] == from[j]))
        })
    })
}

#[test]
fn a_robot_told_to_wait_turns_towards_the_move_it_wanted() {
    // The front robot of two waits for a free cell to its north while facing east; the
    // one behind it wanted to follow east and already faces that way.
    let dims = Dims {
        width: 3,
        height: 2,
    };
    let pos = [Cell::new(1, 1), Cell::new(1, 0)];
    let heads = [Heading::East, Heading::East];
    let mut acts = [Action::Wait; 2];
    let cmds = realize(
        dims,
        &pos,
        &[true; 2],
        &heads,
        &mut acts,
        &[Action::Up, Action::Right],
    );
    assert_eq!(cmds, [Command::TurnCcw, Command::Wait]);
    assert_eq!(acts, [Action::Wait; 2], "both keep their cells");
    // Without a wish, a wait is a wait.
    let cmds = realize(dims, &pos, &[true; 2], &heads, &mut acts, &[]);
    assert_eq!(cmds, [Command::Wait; 2]);
}

proptest! {
    #[test]
    fn realized_commands_stay_conflict_free(
        cells in proptest::collection::btree_set(0u32..36, 1..12),
        wants in proptest::collection::vec(0u8..5, 12),
        heads in proptest::collection::vec(0u8..4, 12),
        wished in proptest::collection::vec(0u8..5, 12),
    ) {
        let dims = Dims { width: 6, height: 6 };
        let pos: Vec<Cell> = cells.iter().map(|&c| dims.cell(c)).collect();
        let n = pos.len();
        // A conflict-free joint move: each robot's wish in turn, kept where it conflicts
        // with none of those kept before it.
        let mut acts = vec![Action::Wait; n];
        for i in 0..n {
            acts[i] = Action::from_index(wants[i]).unwrap();
            if !conflict_free(dims, &pos, &acts) {
                acts[i] = Action::Wait;
            }
        }
        let heads: Vec<Heading> = (0..n).map(|i| Heading::ALL[heads[i] as usize]).collect();
        let planned = acts.clone();
        // The planner's first choices before the resolution (any move at all).
        let wished: Vec<Action> = (0..n).map(|i| Action::from_index(wished[i]).unwrap()).collect();
        let cmds = realize(dims, &pos, &vec![true; n], &heads, &mut acts, &wished);
        prop_assert!(conflict_free(dims, &pos, &acts));
        for i in 0..n {
            prop_assert_eq!(acts[i], cmds[i].movement(heads[i]));
            if cmds[i] == Command::Forward {
                prop_assert_eq!(acts[i], planned[i]);
            } else {
                prop_assert_eq!(acts[i], Action::Wait);
            }
            if planned[i] != Action::Wait && Heading::of(planned[i]) != Some(heads[i]) {
                prop_assert_eq!(cmds[i], toward(heads[i], planned[i]));
            }
            if planned[i] == Action::Wait {
                // A robot told to wait never drives; it turns towards its wish, if any.
                let turn = toward(heads[i], wished[i]);
                let want = if turn == Command::Forward { Command::Wait } else { turn };
                prop_assert_eq!(cmds[i], want);
            }
        }
    }
}
