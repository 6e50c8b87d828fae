//! The hybrid controller and the learned policy's run-time state, with the real ONNX
//! Runtime and the tiny test model of `tests/fixtures/`.

use chs::catalog::PolicyKind;
use chs::fleet::PolicySetup;
use chs::grid::{Action, Cell, Grid};
use chs::hybrid::{Hybrid, HybridConfig, Ranking, Reason};
use chs::knowledge::{FleetKnowledge, KnowledgeMode, ShareConfig};
use chs::learned::brain::{Brain, Sampling};
use chs::learned::encode::ObstacleSource;
use chs::learned::onnx::{LoadOptions, PolicyModel};
use chs::maps::{parse_ascii, Instance};
use chs::sim::{agent_windows, obstacle_windows, CollisionSystem, FleetObs, OnTarget, SimConfig};
use std::sync::Arc;

fn model() -> Arc<PolicyModel> {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/tiny_policy.onnx"
    );
    Arc::new(PolicyModel::load(path.as_ref(), &LoadOptions::default()).expect("tiny model loads"))
}

/// Observations of agents at `pos` heading to `goals` on `grid`, radius 4.
fn observe(grid: &Grid, pos: &[Cell], goals: &[Cell], step: u32) -> FleetObs {
    let d = grid.dims();
    let mut occ = vec![u32::MAX; d.len()];
    for (i, p) in pos.iter().enumerate() {
        occ[d.idx(*p) as usize] = i as u32;
    }
    let mut o = FleetObs {
        radius: 4,
        step,
        dims: Some(d),
        positions: pos.to_vec(),
        goals: goals.to_vec(),
        active: vec![true; pos.len()],
        ..Default::default()
    };
    obstacle_windows(grid, pos, 4, &mut o.obstacles);
    agent_windows(d, &occ, pos, 4, &mut o.agents);
    o
}

fn setup(grid: &Grid, agents: usize) -> PolicySetup<'_> {
    PolicySetup {
        dims: grid.dims(),
        collision: CollisionSystem::Priority,
        on_target: chs::sim::OnTarget::Finish,
        agents,
        share: ShareConfig {
            mode: KnowledgeMode::Full,
            period: 1,
            range: None,
        },
        known: Some(grid),
        seed: 1,
    }
}

#[test]
fn switching_reasons_follow_the_paper() {
    let grid = parse_ascii(&"..........\n".repeat(10)).unwrap();
    // Agent 0 at (5,5) with five others around it: crowded. Agent 6 far away: D* Lite.
    let mut pos = vec![
        Cell::new(5, 5),
        Cell::new(4, 4),
        Cell::new(4, 6),
        Cell::new(6, 4),
        Cell::new(6, 6),
        Cell::new(5, 3),
    ];
    pos.push(Cell::new(0, 9));
    let goals: Vec<Cell> = (0..7).map(|i| Cell::new(9, i)).collect();
    let mut h = Hybrid::new(&setup(&grid, 7), model(), HybridConfig::default()).unwrap();
    let mut actions = Vec::new();
    h.step(&observe(&grid, &pos, &goals, 0), &mut actions)
        .unwrap();
    assert_eq!(h.decisions()[0].reason, Reason::Crowded);
    assert_eq!(h.decisions()[6].reason, Reason::Dstar);
    // Both moves are a step nearer (9, 6); the default ranking draws between them.
    assert!(
        matches!(h.decisions()[6].action, Action::Down | Action::Left),
        "D* Lite heads for (9, 6), got {:?}",
        h.decisions()[6].action
    );
    // With a higher threshold, nobody is crowded.
    let cfg = HybridConfig {
        crowd_threshold: 5,
        ..Default::default()
    };
    let mut h = Hybrid::new(&setup(&grid, 7), model(), cfg).unwrap();
    h.step(&observe(&grid, &pos, &goals, 0), &mut actions)
        .unwrap();
    assert_eq!(h.decisions()[0].reason, Reason::Dstar);
}

#[test]
fn progress_ranking_draws_between_equally_short_moves() {
    // A lone agent at (0, 9) with its goal at (9, 0): left and down are both a step
    // nearer. The default ranking draws between them (seeded by the session seed); ranking
    // by the agent's own choice always takes D* Lite's planned move.
    let grid = parse_ascii(&"..........\n".repeat(10)).unwrap();
    let (pos, goals) = (vec![Cell::new(0, 9)], vec![Cell::new(9, 0)]);
    let first_moves = |ranking: Ranking| {
        (0..16)
            .map(|seed| {
                let cfg = HybridConfig {
                    ranking,
                    ..Default::default()
                };
                let mut s = setup(&grid, 1);
                s.seed = seed;
                let mut h = Hybrid::new(&s, model(), cfg).unwrap();
                let mut actions = Vec::new();
                h.step(&observe(&grid, &pos, &goals, 0), &mut actions)
                    .unwrap();
                actions[0]
            })
            .collect::<std::collections::HashSet<Action>>()
    };
    let drawn = first_moves(Ranking::Progress);
    assert_eq!(drawn, [Action::Left, Action::Down].into_iter().collect());
    assert_eq!(
        first_moves(Ranking::Choice).len(),
        1,
        "always the planned move"
    );
}

#[test]
fn under_priority_a_lower_index_occupant_counts_as_moving_away() {
    // Agent 1 at (5, 5) heads for (9, 9): down and right are both a step nearer. Down
    // stands agent 0, right agent 2, both leaving. POGEMA's `priority` executor moves agent 0
    // before agent 1, so following it works; agent 2 moves after, so following it would be
    // refused: agent 1 always takes down. Under `soft` both work and it draws.
    let grid = parse_ascii(&"..........\n".repeat(10)).unwrap();
    let pos = vec![Cell::new(6, 5), Cell::new(5, 5), Cell::new(5, 6)];
    let goals = vec![Cell::new(9, 5), Cell::new(9, 9), Cell::new(5, 9)];
    let moves = |collision: CollisionSystem| {
        (0..16)
            .map(|seed| {
                let mut s = setup(&grid, 3);
                s.seed = seed;
                s.collision = collision;
                let mut h = Hybrid::new(&s, model(), HybridConfig::default()).unwrap();
                let mut actions = Vec::new();
                h.step(&observe(&grid, &pos, &goals, 0), &mut actions)
                    .unwrap();
                actions[1]
            })
            .collect::<std::collections::HashSet<Action>>()
    };
    assert_eq!(
        moves(CollisionSystem::Priority),
        [Action::Down].into_iter().collect()
    );
    assert_eq!(
        moves(CollisionSystem::Soft),
        [Action::Down, Action::Right].into_iter().collect()
    );
}

#[test]
fn contraflow_sends_an_agent_down_the_other_lane() {
    // Two lanes. Agent 1 walks left along the top lane for six steps while agent 0 is not
    // yet on the map; then agent 0 appears at (1, 0) heading for (0, 9). Up and right are
    // both a step nearer; with the contraflow weight on, the top lane's oncoming traffic
    // makes right the only step nearer, every time. With it off the ranking draws.
    let grid = parse_ascii(&"..........\n".repeat(2)).unwrap();
    let goals = vec![Cell::new(0, 9), Cell::new(0, 0)];
    let first_moves = |flow: f32| {
        (0..16)
            .map(|seed| {
                let cfg = HybridConfig {
                    flow,
                    ..Default::default()
                };
                let mut s = setup(&grid, 2);
                s.seed = seed;
                let mut h = Hybrid::new(&s, model(), cfg).unwrap();
                let mut actions = Vec::new();
                let mut pos = vec![Cell::new(1, 0), Cell::new(0, 8)];
                for t in 0..6 {
                    let mut o = observe(&grid, &pos, &goals, t);
                    o.active[0] = false;
                    h.step(&o, &mut actions).unwrap();
                    assert_eq!(actions[1], Action::Left, "agent 1 walks the top lane");
                    pos[1].col -= 1;
                }
                h.step(&observe(&grid, &pos, &goals, 6), &mut actions)
                    .unwrap();
                actions[0]
            })
            .collect::<std::collections::HashSet<Action>>()
    };
    assert_eq!(first_moves(1.0), [Action::Right].into_iter().collect());
    assert_eq!(
        first_moves(0.0),
        [Action::Up, Action::Right].into_iter().collect()
    );
}

#[test]
fn bad_flow_settings_are_refused_by_name() {
    let grid = parse_ascii("....").unwrap();
    let bad = [
        (
            HybridConfig {
                flow: -1.0,
                ..Default::default()
            },
            "flow weight",
        ),
        (
            HybridConfig {
                flow: f32::NAN,
                ..Default::default()
            },
            "flow weight",
        ),
        (
            HybridConfig {
                flow_decay: 1.0,
                ..Default::default()
            },
            "flow decay",
        ),
        (
            HybridConfig {
                flow_refresh: 0,
                ..Default::default()
            },
            "flow refresh",
        ),
    ];
    for (cfg, what) in bad {
        let err = Hybrid::new(&setup(&grid, 1), model(), cfg)
            .err()
            .expect("refused");
        assert!(err.to_string().contains(what), "{err:?} should name {what}");
    }
}

#[test]
fn a_loop_and_a_missing_path_hand_over_to_the_policy() {
    // Agent 0 walled in at (0,0) with its goal outside: no path. Agent 1 goes left and
    // back: x_t == x_{t-2} with a move in between is a loop at the third step.
    let grid = parse_ascii(".@....\n@@....\n......\n").unwrap();
    let goals = vec![Cell::new(2, 0), Cell::new(2, 2)];
    let reasons = |cfg: HybridConfig, walk: [Cell; 3]| -> (Vec<Reason>, _) {
        let mut h = Hybrid::new(&setup(&grid, 2), model(), cfg).unwrap();
        let mut actions = Vec::new();
        let reasons = (0..3)
            .map(|t| {
                let pos = vec![Cell::new(0, 0), walk[t as usize]];
                h.step(&observe(&grid, &pos, &goals, t), &mut actions)
                    .unwrap();
                assert_eq!(h.decisions()[0].reason, Reason::NoPath);
                h.decisions()[1].reason
            })
            .collect();
        (reasons, h.hybrid_stats())
    };
    let back_and_forth = [Cell::new(2, 5), Cell::new(2, 4), Cell::new(2, 5)];
    let (r, _) = reasons(HybridConfig::default(), back_and_forth);
    assert_eq!(r, vec![Reason::Dstar, Reason::Dstar, Reason::Loop]);
    // Standing still is waiting, not looping (the paper's rule counted it).
    let (r, _) = reasons(HybridConfig::default(), [Cell::new(2, 5); 3]);
    assert_eq!(r, vec![Reason::Dstar; 3]);
    // Without loop detection the agent stays with D* Lite.
    let cfg = HybridConfig {
        loop_detection: false,
        ..Default::default()
    };
    let (r, s) = reasons(cfg, back_and_forth);
    assert_eq!(r[2], Reason::Dstar);
    assert_eq!((s.no_path, s.looped), (3, 0));
}

/// One 64-step `chs` episode on a 16x16 map with 24 agents, under `priority` collisions.
fn episode(seed: u64, model: &Arc<PolicyModel>, cfg: HybridConfig) -> chs::sim::EpisodeMetrics {
    run_episode(16, 24, 64, seed, model, cfg).0
}

/// One `chs` episode on a `size` x `size` map at 20 % with `agents` agents, `max_steps`
/// steps under `priority` collisions: its metrics, steps and counters.
fn run_episode(
    size: u32,
    agents: usize,
    max_steps: u32,
    seed: u64,
    model: &Arc<PolicyModel>,
    cfg: HybridConfig,
) -> (chs::sim::EpisodeMetrics, u32, chs::fleet::PolicyStats) {
    let inst = Instance::random(size, 0.2, agents, seed).unwrap();
    let sim = SimConfig {
        obs_radius: 4,
        on_target: OnTarget::Finish,
        collision: CollisionSystem::Priority,
        max_steps,
        seed,
    };
    let share = ShareConfig::default();
    let (metrics, steps, _, _, stats) = chs::bench::run_episode(
        &inst,
        sim,
        PolicyKind::Chs,
        share,
        Default::default(),
        Some(model.clone()),
        cfg,
    )
    .unwrap();
    (metrics, steps, stats)
}

#[test]
fn the_shield_leaves_no_conflicts_in_any_episode() {
    let m = model();
    for seed in 0..6 {
        let metrics = episode(seed, &m, HybridConfig::default());
        assert_eq!(metrics.conflicts, 0, "seed {seed}");
        assert_eq!(
            metrics.obstacle_bumps, 0,
            "seed {seed}: the shield never drives into a known wall"
        );
    }
    // Without the shield (and without inheritance) the same untrained policy does produce
    // conflicts.
    let cfg = HybridConfig {
        shield: false,
        inherit: false,
        ..Default::default()
    };
    let total: u64 = (0..6).map(|seed| episode(seed, &m, cfg).conflicts).sum();
    assert!(total > 0, "the ablation must show what the shield removes");
}

/// A `chs` episode of [`episode`]'s kind on a bigger floor (32x32, 96 agents, 160 steps)
/// under a step budget, with its counters.
fn budgeted_episode(
    seed: u64,
    model: &Arc<PolicyModel>,
    budget: Option<f64>,
) -> (chs::sim::EpisodeMetrics, u32, chs::fleet::PolicyStats) {
    let cfg = HybridConfig {
        step_budget_ms: budget,
        ..Default::default()
    };
    run_episode(32, 96, 160, seed, model, cfg)
}

/// A budget the steps never reach decides exactly what no budget decides (the network
/// measured on a first small batch included), and counts no fallback.
#[test]
fn a_budget_never_reached_changes_nothing() {
    let m = model();
    for seed in 0..2 {
        let (free, ..) = budgeted_episode(seed, &m, None);
        let (loose, _, stats) = budgeted_episode(seed, &m, Some(60_000.0));
        assert_eq!(free, loose, "seed {seed}");
        let f = stats.fallbacks;
        assert!(
            f.budgeted_steps > 0 && !f.any() && f.cut_steps == 0,
            "{f:?}"
        );
    }
}

/// Under a budget far too small for the fleet, every part falls back, each is counted,
/// and the joint action stays conflict-free and out of known walls: the agents still get
/// somewhere, by their last plans and the Manhattan distance.
#[test]
fn a_tight_budget_falls_back_safely_and_counts_it() {
    let m = model();
    for seed in 0..2 {
        let (metrics, steps, stats) = budgeted_episode(seed, &m, Some(0.1));
        let f = stats.fallbacks;
        assert_eq!(metrics.conflicts, 0, "seed {seed}");
        assert_eq!(metrics.obstacle_bumps, 0, "seed {seed}");
        assert_eq!(
            f.budgeted_steps, steps as u64,
            "every step ran under the budget"
        );
        assert!(f.cut_steps > 0 && f.no_plan > 0 && f.kept_plan > 0, "{f:?}");
        assert!(
            metrics.goals_reached > 0,
            "seed {seed}: nobody arrived under the fallbacks"
        );
    }
    assert!(
        chs::hybrid::HybridConfig {
            step_budget_ms: Some(0.0),
            ..Default::default()
        }
        .validate()
        .unwrap_err()
        .to_string()
        .contains("step budget must be between 0.1 and 60000 ms, got 0"),
        "a budget out of range is refused by name"
    );
}

/// One agent at (3, 3) heading to (7, 7) on an empty 8x8 map: its own knowledge after one
/// observation, and that observation.
fn lone_agent(grid: &Grid) -> (FleetKnowledge, FleetObs) {
    let share = ShareConfig {
        mode: KnowledgeMode::Local,
        period: 1,
        range: None,
    };
    let mut k = FleetKnowledge::new(share, grid.dims(), 1, None).unwrap();
    let o = observe(grid, &[Cell::new(3, 3)], &[Cell::new(7, 7)], 0);
    k.observe(&o);
    (k, o)
}

#[test]
fn recurrent_state_is_kept_and_reset() {
    let grid = parse_ascii(&"........\n".repeat(8)).unwrap();
    let (k, o) = lone_agent(&grid);
    let pos = [Cell::new(3, 3)];
    let mut b = Brain::new(model(), ObstacleSource::Memory, Sampling::Argmax, 0, 1);
    let first = b.decide(&k, &o, &[0]).unwrap()[0].1;
    let second = b.decide(&k, &o, &[0]).unwrap()[0].1;
    assert_ne!(
        first, second,
        "the same input with a carried GRU state gives other outputs"
    );
    b.reset(0);
    let again = b.decide(&k, &o, &[0]).unwrap()[0].1;
    assert_eq!(first, again, "after a reset the state starts from zero");
    // A new goal also starts a new recurrent episode.
    let _ = b.decide(&k, &o, &[0]).unwrap();
    let o2 = observe(&grid, &pos, &[Cell::new(0, 0)], 1);
    let fresh = {
        let mut b2 = Brain::new(model(), ObstacleSource::Memory, Sampling::Argmax, 0, 1);
        b2.decide(&k, &o2, &[0]).unwrap()[0].1
    };
    assert_eq!(b.decide(&k, &o2, &[0]).unwrap()[0].1, fresh);
}

#[test]
fn guidance_reweights_the_policy_before_it_chooses() {
    let grid = parse_ascii(&"........\n".repeat(8)).unwrap();
    let (k, o) = lone_agent(&grid);
    let mut plain = Brain::new(model(), ObstacleSource::Memory, Sampling::Sample, 7, 1);
    let mut guided = Brain::new(model(), ObstacleSource::Memory, Sampling::Sample, 7, 1);
    let p = plain.decide(&k, &o, &[0]).unwrap()[0].1;
    // Weights 2 and 1/2 on two moves: the probabilities are the network's times the
    // weights, renormalised.
    let w = [1.0, 0.5, 2.0, 1.0, 1.0];
    let (_, q) = guided.decide_guided(&k, &o, &[0], &[w]).unwrap()[0];
    let z: f32 = p.iter().zip(&w).map(|(p, w)| p * w).sum();
    for j in 0..5 {
        assert!((q[j] - p[j] * w[j] / z).abs() < 1e-5, "{q:?} vs {p:?}");
    }
    // A weight of zero on every action but one leaves only that one to draw.
    let mut only = Brain::new(model(), ObstacleSource::Memory, Sampling::Sample, 7, 1);
    let (a2, q2) = only
        .decide_guided(&k, &o, &[0], &[[0.0, 0.0, 0.0, 0.0, 1.0]])
        .unwrap()[0];
    assert_eq!(a2, Action::Right);
    assert!((q2[4] - 1.0).abs() < 1e-6);
}

#[test]
fn guidance_must_be_positive() {
    let grid = parse_ascii(&"....\n".repeat(4)).unwrap();
    for bad in [0.0, -1.0, f32::NAN, f32::INFINITY] {
        let cfg = HybridConfig {
            guidance: bad,
            ..HybridConfig::default()
        };
        let err = Hybrid::new(&setup(&grid, 1), model(), cfg).err().unwrap();
        assert!(err.to_string().contains("guidance"), "{err}");
    }
}

/// An adviser that always says wait.
struct AlwaysWait(Vec<Action>);

impl chs::hybrid::Adviser for AlwaysWait {
    fn advise(&mut self, obs: &FleetObs) -> &[Action] {
        self.0 = vec![Action::Wait; obs.len()];
        &self.0
    }
}

#[test]
fn a_proposal_comes_first_and_an_adviser_stands_in_for_the_network() {
    // Two agents far apart, each with a free step nearer its goal, both in policy mode
    // (threshold 0, range 9: the other one counts as near). The adviser proposes waiting.
    // Under the progress ranking its word only breaks ties, so both take a step nearer;
    // under `proposal` the proposal comes first, and with no conflict both wait.
    let grid = parse_ascii(&"..........\n".repeat(10)).unwrap();
    let pos = vec![Cell::new(0, 0), Cell::new(9, 9)];
    let goals = vec![Cell::new(0, 5), Cell::new(9, 4)];
    let moves = |ranking: Ranking| {
        let cfg = HybridConfig {
            crowd_threshold: 0,
            crowd_range: 9,
            crowd_policy: chs::hybrid::CrowdPolicy::Learned,
            network_ties_only: false,
            ranking,
            ..Default::default()
        };
        let mut h = Hybrid::new(&setup(&grid, 2), model(), cfg)
            .unwrap()
            .with_adviser(Box::new(AlwaysWait(Vec::new())));
        let mut actions = Vec::new();
        h.step(&observe(&grid, &pos, &goals, 0), &mut actions)
            .unwrap();
        assert!(h.decisions().iter().all(|d| d.reason == Reason::Crowded));
        actions
    };
    assert_eq!(moves(Ranking::Progress), vec![Action::Right, Action::Left]);
    assert_eq!(moves(Ranking::Proposal), vec![Action::Wait, Action::Wait]);
}

#[test]
fn a_robot_parked_on_its_goal_steps_aside_for_one_still_on_its_way() {
    // A corridor with one side pocket. Robot P is parked on its goal in the middle, above
    // the pocket; robot M must pass it to reach the far end. Arrived robots stay
    // (`on_target = nothing`), as on a real floor. P must yield (PIBT's priority of an
    // agent on its goal starts again) whatever the agents' fixed tie-break, so the two
    // index orders are both tried: before the fix one of them left M waiting behind P
    // until the step limit.
    let inst_for = |parked_first: bool| {
        let grid = parse_ascii(".......\n###.###\n").unwrap();
        let (m, p) = (
            (Cell::new(0, 0), Cell::new(0, 6)),
            (Cell::new(0, 3), Cell::new(0, 3)),
        );
        let ((s0, g0), (s1, g1)) = if parked_first { (p, m) } else { (m, p) };
        Instance {
            grid,
            starts: vec![s0, s1],
            goals: vec![g0, g1],
        }
    };
    for parked_first in [false, true] {
        for collision in [CollisionSystem::Priority, CollisionSystem::Simultaneous] {
            let inst = inst_for(parked_first);
            let sim = SimConfig {
                collision,
                on_target: OnTarget::Nothing,
                max_steps: 64,
                ..Default::default()
            };
            let mut env = chs::sim::Env::new(&inst, sim).unwrap();
            let mut s = setup(&inst.grid, 2);
            s.collision = collision;
            s.on_target = OnTarget::Nothing;
            let mut h = Hybrid::new(&s, model(), HybridConfig::default()).unwrap();
            let (mut obs, mut actions) = (FleetObs::default(), Vec::new());
            while !env.is_done() {
                env.observe(&mut obs);
                h.step(&obs, &mut actions).unwrap();
                env.step(&actions);
            }
            let m = env.metrics();
            assert_eq!(
                m.isr, 1.0,
                "parked first: {parked_first}, {collision:?}: not both home in 64 steps"
            );
            assert!(
                env.step_count() < 20,
                "parked first: {parked_first}, {collision:?}: {} steps",
                env.step_count()
            );
        }
    }
}
