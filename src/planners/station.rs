//! Shared goals (a station several robots deliver to): the rule that makes a robot wait
//! its turn instead of pushing the robot that holds the station off it.
//!
//! Priority inheritance lets a robot on its way push aside a robot parked on its goal
//! (PIBT's priority is 0 there), which is right for a robot passing through, and wrong for
//! a robot whose goal is that very cell: on an open floor the queue then takes turns on the
//! station every step (one pushes the holder off, steps on, is pushed off by the next),
//! and none of them keeps it. So a cell where another robot stands on its own goal is not
//! an option for a robot with the same goal: it waits near, and enters once the holder
//! has left (the controller gave it its next errand) or was moved aside by someone passing
//! through. `docs/shared-goals.md` has the semantics; the hybrid's inheritance, the
//! full-information PIBT and the never-stuck fallback all apply this rule.

/// No agent on a cell.
const NONE: u32 = u32::MAX;

/// Whether agent `i`'s goal is held by another agent: one stands on it now and it is that
/// agent's goal too. `goals` and `occ_now` are cell indices and the agent on each cell.
pub fn goal_held(i: usize, goals: &[u32], occ_now: &[u32]) -> bool {
    let Some(&g) = goals.get(i) else {
        return false;
    };
    match occ_now.get(g as usize) {
        Some(&j) if j != NONE && j as usize != i => goals.get(j as usize) == Some(&g),
        _ => false,
    }
}

/// Takes agent `i`'s goal out of its options while another agent holds it.
pub fn keep_out_of_held_goal(options: &mut Vec<u32>, i: usize, goals: &[u32], occ_now: &[u32]) {
    if goal_held(i, goals, occ_now) {
        let g = goals[i];
        options.retain(|&c| c != g);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_held_station_is_no_option_for_its_queue() {
        // Cells 0..4; agent 0 holds cell 2 (its goal); agent 1 shares the goal, agent 2
        // only passes through.
        let goals = [2, 2, 4];
        let occ = [NONE, 1, 0, 2];
        assert!(goal_held(1, &goals, &occ));
        assert!(!goal_held(0, &goals, &occ), "the holder itself");
        assert!(!goal_held(2, &goals, &occ));
        let mut opts = vec![2, 1, 3];
        keep_out_of_held_goal(&mut opts, 1, &goals, &occ);
        assert_eq!(opts, vec![1, 3]);
        let mut opts = vec![2, 3];
        keep_out_of_held_goal(&mut opts, 2, &goals, &occ);
        assert_eq!(
            opts,
            vec![2, 3],
            "a robot passing through may push the holder aside"
        );
    }
}
