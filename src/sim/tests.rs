//! The simulator's rules, episode by episode: arrivals in each `on_target` mode, conflicts,
//! bumps, windows at the border, dynamic obstacles.

use super::*;
use crate::grid::Action;
use crate::maps::parse_ascii;

fn inst(map: &str, starts: &[(u32, u32)], goals: &[(u32, u32)]) -> Instance {
    Instance {
        grid: parse_ascii(map).unwrap(),
        starts: starts.iter().map(|&(r, c)| Cell::new(r, c)).collect(),
        goals: goals.iter().map(|&(r, c)| Cell::new(r, c)).collect(),
    }
}

fn cfg(on_target: OnTarget, collision: CollisionSystem) -> SimConfig {
    SimConfig {
        obs_radius: 1,
        on_target,
        collision,
        max_steps: 10,
        seed: 1,
    }
}

#[test]
fn finish_removes_arrived_agents() {
    let i = inst(".....\n", &[(0, 0), (0, 2)], &[(0, 1), (0, 4)]);
    let mut env = Env::new(&i, cfg(OnTarget::Finish, CollisionSystem::Priority)).unwrap();
    env.step(&[Action::Right, Action::Right]);
    assert!(!env.is_active(0), "agent 0 arrived and left");
    // Agent 1 now at 3; agent 0's goal cell is free for anyone.
    let out = env.step(&[Action::Wait, Action::Right]);
    assert_eq!(out.arrived, vec![1]);
    assert!(env.is_done());
    let m = env.metrics();
    assert_eq!(
        (m.csr, m.isr, m.el, m.makespan, m.sum_of_costs),
        (1.0, 1.0, 2, 2, 3)
    );
    assert_eq!(m.mean_arrival, 1.5);
    assert_eq!(m.lower_bound, 2);
}

#[test]
fn nothing_keeps_agents_and_needs_all_on_goal() {
    let i = inst("....\n", &[(0, 0), (0, 3)], &[(0, 1), (0, 2)]);
    let mut env = Env::new(&i, cfg(OnTarget::Nothing, CollisionSystem::Priority)).unwrap();
    env.step(&[Action::Right, Action::Wait]);
    assert!(env.is_active(0));
    assert!(!env.is_done());
    env.step(&[Action::Right, Action::Left]);
    // Agent 0 moved off its goal into 2 first (lower index); agent 1 is blocked.
    assert_eq!(env.position(0), Cell::new(0, 2));
    assert_eq!(env.metrics().blocked_moves, 1);
    assert_eq!(env.metrics().isr, 0.0);
    env.step(&[Action::Left, Action::Wait]);
    env.step(&[Action::Wait, Action::Left]);
    assert!(env.is_done());
    assert_eq!(env.metrics().csr, 1.0);
}

#[test]
fn restart_draws_new_goals_in_the_component() {
    let i = inst("...@.\n", &[(0, 0)], &[(0, 1)]);
    let mut env = Env::new(&i, cfg(OnTarget::Restart, CollisionSystem::Priority)).unwrap();
    let out = env.step(&[Action::Right]);
    assert_eq!(out.new_goals, vec![0]);
    let g = env.goal(0);
    assert!(g == Cell::new(0, 0) || g == Cell::new(0, 2), "{g}");
    assert!(env.is_active(0));
    assert_eq!(env.metrics().goals_reached, 1);
}

#[test]
fn conflicts_are_counted_before_resolution() {
    // 0 and 1 swap; 2 and 3 both want cell (1,2).
    let i = inst(
        "....\n....\n",
        &[(0, 0), (0, 1), (1, 1), (1, 3)],
        &[(0, 3), (1, 0), (0, 2), (0, 0)],
    );
    let mut env = Env::new(&i, cfg(OnTarget::Finish, CollisionSystem::Soft)).unwrap();
    env.step(&[Action::Right, Action::Left, Action::Right, Action::Left]);
    let m = env.metrics();
    assert_eq!(m.swap_conflicts, 1);
    assert_eq!(m.vertex_conflicts, 1);
    assert_eq!(m.blocked_moves, 4);
    assert!(no_shared_cells(&env));
}

#[test]
fn obstacle_bumps_become_waits() {
    let i = inst(".@\n..\n", &[(0, 0)], &[(1, 1)]);
    let mut env = Env::new(&i, cfg(OnTarget::Finish, CollisionSystem::Priority)).unwrap();
    env.step(&[Action::Right]);
    env.step(&[Action::Up]);
    assert_eq!(env.position(0), Cell::new(0, 0));
    assert_eq!(env.metrics().obstacle_bumps, 2);
}

#[test]
fn observation_windows_at_the_border() {
    let i = inst("..@\n...\n", &[(0, 0), (1, 1)], &[(1, 2), (0, 0)]);
    let env = Env::new(&i, cfg(OnTarget::Finish, CollisionSystem::Priority)).unwrap();
    let mut o = FleetObs::default();
    env.observe(&mut o);
    assert_eq!(o.side(), 3);
    // Agent 0 at the top-left corner: the top row and left column are outside.
    assert_eq!(o.obstacle_window(0), &[1, 1, 1, 1, 0, 0, 1, 0, 0]);
    assert_eq!(o.agent_window(0), &[0, 0, 0, 0, 1, 0, 0, 0, 1]);
    assert_eq!(o.obstacle_window(1), &[0, 0, 1, 0, 0, 0, 1, 1, 1]);
    assert_eq!(o.goal_in_window(0), (2, 2));
    assert!(o.sees_agent_at(0, Cell::new(1, 1)));
}

#[test]
fn dynamic_obstacles_wait_for_the_cell_to_clear() {
    let i = inst("...\n", &[(0, 0)], &[(0, 2)]);
    let mut env = Env::new(&i, cfg(OnTarget::Finish, CollisionSystem::Priority)).unwrap();
    env.schedule(vec![
        DynamicEvent {
            step: 1,
            cell: Cell::new(0, 1),
            blocked: true,
        },
        DynamicEvent {
            step: 1,
            cell: Cell::new(0, 0),
            blocked: true,
        },
    ])
    .unwrap();
    // The agent moves to (0,1): that block is deferred, (0,0) is blocked behind it.
    let out = env.step(&[Action::Right]);
    assert_eq!(out.map_changes, vec![(Cell::new(0, 0), true)]);
    let out = env.step(&[Action::Right]);
    assert_eq!(out.map_changes, vec![(Cell::new(0, 1), true)]);
    assert!(env.grid().blocked_at(Cell::new(0, 1)));
    assert!(env.is_done());
}

/// The task streams' tests (`tasks.rs`), which drive a world.
mod tasks {
    use super::*;
    use crate::grid::Action;
    use crate::maps::{parse_ascii, Instance};
    use crate::sim::tasks::draw_other;
    use crate::sim::TaskStream;
    use crate::sim::{OnTarget, SimConfig};

    fn corridor(tasks: impl Fn(&Grid) -> TaskStream, steps: u32) -> Env {
        let grid = parse_ascii("...\n").unwrap();
        let inst = Instance {
            grid: grid.clone(),
            starts: vec![Cell::new(0, 0)],
            goals: vec![Cell::new(0, 2)],
        };
        let cfg = SimConfig {
            on_target: OnTarget::Restart,
            max_steps: steps,
            ..SimConfig::default()
        };
        let mut env = Env::new(&inst, cfg).unwrap();
        env.set_tasks(tasks(&grid)).unwrap();
        env
    }

    /// Drives the one robot straight at its goal until the episode ends.
    fn drive(env: &mut Env) -> Vec<Cell> {
        let mut goals = vec![env.goal(0)];
        while !env.is_done() {
            let (p, g) = (env.position(0), env.goal(0));
            let a = if g.col > p.col {
                Action::Right
            } else {
                Action::Left
            };
            if !env.step(&[a]).new_goals.is_empty() {
                goals.push(env.goal(0));
            }
        }
        goals
    }

    /// Throughput by hand: a robot shuttling between the two ends of a 3-cell corridor
    /// reaches a goal every 2 steps, so 8 steps give 4 goals and a throughput of 0.5,
    /// POGEMA's `avg_throughput` (goals reached / `max_episode_steps`).
    #[test]
    fn throughput_of_a_shuttle() {
        let mut env = corridor(
            |g| TaskStream::errands(g, &[Cell::new(0, 2)], &[Cell::new(0, 0)]).unwrap(),
            8,
        );
        let goals = drive(&mut env);
        let m = env.metrics();
        assert_eq!(m.goals_reached, 4);
        assert_eq!(m.throughput, 0.5);
        assert_eq!(m.el, 8);
        let expect: Vec<Cell> = [2, 0, 2, 0, 2].iter().map(|&c| Cell::new(0, c)).collect();
        assert_eq!(goals, expect, "shelf, station, shelf, ... in turn");
    }

    #[test]
    fn errands_alternate_between_shelves_and_stations() {
        let grid = parse_ascii(".....\n.....\n.....\n").unwrap();
        let shelves: Vec<Cell> = (0..5).map(|c| Cell::new(0, c)).collect();
        let stations = vec![Cell::new(2, 0), Cell::new(2, 4)];
        let inst = Instance {
            grid: grid.clone(),
            starts: vec![Cell::new(1, 2)],
            goals: vec![Cell::new(0, 1)],
        };
        let cfg = SimConfig {
            on_target: OnTarget::Restart,
            max_steps: 200,
            seed: 3,
            ..SimConfig::default()
        };
        let mut env = Env::new(&inst, cfg.clone()).unwrap();
        env.set_tasks(TaskStream::errands(&grid, &shelves, &stations).unwrap())
            .unwrap();
        let mut seen = vec![env.goal(0)];
        while !env.is_done() {
            let (p, g) = (env.position(0), env.goal(0));
            let a = if g.row > p.row {
                Action::Down
            } else if g.row < p.row {
                Action::Up
            } else if g.col > p.col {
                Action::Right
            } else {
                Action::Left
            };
            if !env.step(&[a]).new_goals.is_empty() {
                seen.push(env.goal(0));
            }
        }
        assert!(seen.len() > 10);
        for (k, g) in seen.iter().enumerate() {
            let list = if k % 2 == 0 { &shelves } else { &stations };
            assert!(list.contains(g), "goal {k} {g}");
        }
        // The same seed draws the same stream.
        let mut again = Env::new(&inst, cfg).unwrap();
        again
            .set_tasks(TaskStream::errands(&grid, &shelves, &stations).unwrap())
            .unwrap();
        assert_eq!(again.tasks(), env.tasks());
    }

    #[test]
    fn a_pool_never_gives_the_cell_the_robot_stands_on() {
        use rand::SeedableRng;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        for _ in 0..500 {
            assert_ne!(draw_other(&mut rng, &[4, 7, 9], 7), 7);
        }
        assert_eq!(draw_other(&mut rng, &[7], 7), 7);
        let mut env = corridor(
            |g| TaskStream::pool(g, &[Cell::new(0, 0), Cell::new(0, 2)]).unwrap(),
            6,
        );
        drive(&mut env);
        assert_eq!(env.metrics().goals_reached, 3);
    }

    #[test]
    fn bad_task_cells_are_refused() {
        let grid = parse_ascii(".@.\n").unwrap();
        let e = TaskStream::pool(&grid, &[Cell::new(0, 1)]).unwrap_err();
        assert!(e.to_string().contains("blocked"), "{e}");
        let e = TaskStream::errands(&grid, &[Cell::new(0, 0)], &[Cell::new(5, 0)]).unwrap_err();
        assert!(e.to_string().contains("station"), "{e}");
        assert!(TaskStream::pool(&grid, &[]).is_err());
    }
}
