//! The never-stuck fallback's tests: a goal behind a goal, every collision system, discovered floors.

use super::super::{Hybrid, HybridConfig, Reason};
use crate::fleet::{FleetPolicy, PolicySetup};
use crate::grid::Cell;
use crate::knowledge::ShareConfig;
use crate::learned::FixedNet;
use crate::maps::{parse_ascii, Instance};
use crate::sim::{CollisionSystem, Env, FleetObs, OnTarget, SimConfig};
use std::sync::Arc;

/// Runs `inst` with arrived robots staying (`nothing`) under `collision`; the step at
/// which every robot stood on its goal (`None`: not within `steps`), and the agent-steps
/// the fallback drove.
pub(crate) fn run(
    inst: &Instance,
    collision: CollisionSystem,
    rescue: bool,
    steps: u32,
) -> (Option<u32>, u64) {
    let sim = SimConfig {
        obs_radius: 2,
        on_target: OnTarget::Nothing,
        collision,
        max_steps: steps,
        seed: 3,
    };
    let mut env = Env::new(inst, sim).unwrap();
    let setup = PolicySetup {
        dims: inst.grid.dims(),
        collision,
        on_target: OnTarget::Nothing,
        agents: inst.agents(),
        share: ShareConfig::default(),
        known: Some(&inst.grid),
        seed: 3,
    };
    let cfg = HybridConfig {
        rescue,
        ..HybridConfig::default()
    };
    let mut h = Hybrid::new(&setup, Arc::new(FixedNet::shipped_shape()), cfg).unwrap();
    let (mut obs, mut actions) = (FleetObs::default(), Vec::new());
    let mut driven = 0;
    while !env.is_done() {
        env.observe(&mut obs);
        h.act(&obs, &mut actions);
        driven += h
            .decisions()
            .iter()
            .filter(|d| d.reason == Reason::Stall)
            .count();
        env.step(&actions);
        assert_eq!(env.metrics().collisions, 0, "{collision:?}: a collision");
        assert_eq!(
            env.metrics().obstacle_bumps,
            0,
            "{collision:?}: sent into a wall"
        );
        assert_eq!(driven as u64, h.stall_stats().agent_steps);
        if (0..inst.agents()).all(|i| env.position(i) == env.goal(i)) {
            return (Some(env.step_count()), driven as u64);
        }
    }
    (None, driven as u64)
}

/// Two robots whose goals lie one behind the other in a dead-end corridor, the robot
/// for the inner goal arriving second: the outer one must back out and come back.
fn goal_behind_goal() -> Instance {
    let grid = parse_ascii("......\n@@@.@@\n@@@.@@\n@@@.@@").unwrap();
    Instance {
        grid,
        starts: vec![Cell::new(0, 2), Cell::new(0, 0)],
        goals: vec![Cell::new(1, 3), Cell::new(3, 3)],
    }
}

#[test]
fn a_goal_behind_a_goal_is_reached_with_the_fallback_under_every_execution() {
    for collision in [
        CollisionSystem::Simultaneous,
        CollisionSystem::Priority,
        CollisionSystem::Soft,
    ] {
        let (without, _) = run(&goal_behind_goal(), collision, false, 120);
        assert_eq!(without, None, "{collision:?}: PIBT alone never gets there");
        let (with, driven) = run(&goal_behind_goal(), collision, true, 120);
        assert!(with.is_some(), "{collision:?}: stuck with the fallback");
        assert!(driven > 0, "{collision:?}: the fallback drove nobody");
    }
}

/// On random floors discovered on the way (seed 7041 sent a robot into a wall its plan
/// took for free, until a wall found on the way dropped the plan), no robot the
/// fallback drives is sent into a wall or another robot, and it does drive some.
#[test]
fn on_discovered_floors_the_fallback_sends_nobody_into_a_wall_or_a_robot() {
    let mut driven = 0;
    for (seed, collision) in [
        (7041, CollisionSystem::Priority),
        (7041, CollisionSystem::Simultaneous),
        (7002, CollisionSystem::Simultaneous),
    ] {
        let inst = Instance::random(40, 0.3, 32, seed).unwrap();
        driven += run(&inst, collision, true, 320).1;
    }
    assert!(driven > 0, "no stalled group on these floors");
}

/// A dead-end corridor whose two outer goals are taken by robots standing on them, the
/// third robot's goal at its end: they must come out, let it pass and go back in, which
/// LaCAM's greedy generator did not find (the corridor puzzle does).
fn two_goals_at_the_mouth() -> Instance {
    let grid = parse_ascii("......\n......\n@@.@@@\n@@.@@@\n@@.@@@\n@@.@@@").unwrap();
    Instance {
        grid,
        starts: vec![Cell::new(0, 2), Cell::new(2, 2), Cell::new(3, 2)],
        goals: vec![Cell::new(5, 2), Cell::new(2, 2), Cell::new(3, 2)],
    }
}

#[test]
fn two_goals_at_a_corridors_mouth_let_the_inner_goal_through_under_every_execution() {
    for collision in [
        CollisionSystem::Simultaneous,
        CollisionSystem::Priority,
        CollisionSystem::Soft,
    ] {
        let (with, driven) = run(&two_goals_at_the_mouth(), collision, true, 160);
        assert!(with.is_some(), "{collision:?}: stuck with the fallback");
        assert!(driven > 0, "{collision:?}: the fallback drove nobody");
    }
}
