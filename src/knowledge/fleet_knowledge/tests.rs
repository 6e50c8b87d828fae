//! Tests of the fleet's knowledge: the three modes, the share rounds and their range, and
//! the common map against the per-agent copies it replaces.

use super::*;
use crate::grid::Passability;
use crate::knowledge::CellState;
use crate::maps::{parse_ascii, Instance};
use crate::sim::{Env, SimConfig};

#[test]
fn learn_reports_flips_only_for_passability() {
    let mut k = Knowledge::unknown(Dims {
        width: 4,
        height: 1,
    });
    assert_eq!(k.learn(1, false), Learned::Confirmed);
    assert_eq!(k.learn(1, false), Learned::Nothing);
    assert_eq!(k.learn(2, true), Learned::Flipped);
    assert_eq!(k.learn(2, false), Learned::Flipped);
    assert_eq!(k.state(3), CellState::Unknown);
    assert!(!k.is_blocked(3), "unknown reads free");
}

fn fleet(mode: KnowledgeMode, range: Option<u32>) -> (Env, FleetKnowledge) {
    // Two agents far apart on a 1x20 corridor with walls at both ends of their views.
    let inst = Instance {
        grid: parse_ascii("@..................@\n").unwrap(),
        starts: vec![Cell::new(0, 2), Cell::new(0, 17)],
        goals: vec![Cell::new(0, 3), Cell::new(0, 16)],
    };
    let env = Env::new(
        &inst,
        SimConfig {
            obs_radius: 2,
            ..Default::default()
        },
    )
    .unwrap();
    let cfg = ShareConfig {
        mode,
        period: 1,
        range,
    };
    let fk = FleetKnowledge::new(cfg, inst.grid.dims(), 2, Some(&inst.grid)).unwrap();
    (env, fk)
}

/// A report from outside is learnt by every view when it comes; hearing its batch
/// again at the next share round undid what the agent had seen since (the wall it
/// stands next to read free).
#[test]
fn an_outside_report_does_not_undo_a_newer_sighting() {
    for copies in [true, false] {
        let (env, mut fk) = fleet(KnowledgeMode::Shared, None);
        if copies {
            fk.keep_copies();
        }
        let mut obs = FleetObs::default();
        env.observe(&mut obs);
        fk.observe(&obs);
        fk.share(0, &obs.positions, &obs.active);
        fk.report(
            0,
            &[Delta {
                cell: 0,
                blocked: false,
            }],
        );
        assert_eq!(fk.view(0).state(0), CellState::Free);
        fk.observe(&obs);
        fk.share(1, &obs.positions, &obs.active);
        assert_eq!(fk.view(0).state(0), CellState::Blocked, "copies: {copies}");
    }
}

#[test]
fn shared_mode_delivers_teammates_deltas() {
    let (env, mut fk) = fleet(KnowledgeMode::Shared, None);
    // What each agent's own copy holds between its sensing and the share round (on
    // the common map, its sightings reach everyone at the round).
    fk.keep_copies();
    let mut obs = FleetObs::default();
    env.observe(&mut obs);
    fk.observe(&obs);
    // Own view has the own wall at col 0 immediately, not the other's at col 19.
    assert_eq!(fk.take_changes(0), vec![0]);
    assert_eq!(fk.view(0).state(19), CellState::Unknown);
    fk.share(0, &obs.positions, &obs.active);
    assert_eq!(fk.view(0).state(19), CellState::Blocked);
    assert_eq!(fk.take_changes(0), vec![19]);
    assert_eq!(
        fk.memory(0).state(19),
        CellState::Unknown,
        "memory holds own sightings only"
    );
    let t = fk.traffic();
    // Each agent sees 5 cells (window of radius 2, one row, all inside the map).
    assert_eq!(t.cells_sent, 10);
    assert_eq!(t.bytes_sent, 50);
    assert_eq!(t.cells_delivered, 10);
    assert_eq!(t.full_sync_bytes, 2 * 5);
    assert_eq!(fk.shared().version(), 10);
    assert_eq!(fk.shared().deltas_since(5).map(<[_]>::len), Some(5));
}

/// The oracle of the common map: agent by agent, the copy each agent would keep. Agents
/// take their changes at different paces, some stop listening (arrived), and cells are
/// reported changed from outside.
#[test]
fn the_common_map_is_what_every_agent_would_have_copied() {
    use rand::{Rng, SeedableRng};
    for seed in 0..6 {
        let inst = Instance::random(24, 0.3, 16, seed).unwrap();
        let dims = inst.grid.dims();
        let mut env = Env::new(
            &inst,
            SimConfig {
                obs_radius: 2,
                ..Default::default()
            },
        )
        .unwrap();
        let cfg = ShareConfig::default();
        let mut common = FleetKnowledge::new(cfg, dims, 16, None).unwrap();
        let mut copies = common.clone();
        copies.keep_copies();
        assert!(common.common() && !copies.common());
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut obs = FleetObs::default();
        for step in 0..80u32 {
            env.observe(&mut obs);
            for k in [&mut common, &mut copies] {
                k.observe(&obs);
                k.share(step, &obs.positions, &obs.active);
            }
            if step % 5 == 2 {
                let d = Delta {
                    cell: rng.random_range(0..dims.len() as u32),
                    blocked: rng.random_bool(0.5),
                };
                common.report(step, &[d]);
                copies.report(step, &[d]);
            }
            for i in 0..16 {
                if !obs.active[i] {
                    continue;
                }
                assert_eq!(
                    common.view(i),
                    copies.view(i),
                    "seed {seed} step {step} agent {i}"
                );
                if (step as usize + i) % (1 + i % 4) == 0 {
                    let (mut a, mut b) = (common.take_changes(i), copies.take_changes(i));
                    a.sort_unstable();
                    a.dedup();
                    b.sort_unstable();
                    b.dedup();
                    assert_eq!(a, b, "changes, seed {seed} step {step} agent {i}");
                }
            }
            assert_eq!(common.shared().version(), copies.shared().version());
            assert_eq!(common.traffic().cells_sent, copies.traffic().cells_sent);
            let actions: Vec<crate::grid::Action> = (0..16)
                .map(|_| crate::grid::Action::ALL[rng.random_range(0..5)])
                .collect();
            env.step(&actions);
        }
        // One map instead of 16 copies (each agent's own memory is kept either way).
        assert!(
            common.bytes() < copies.bytes(),
            "{} against {}",
            common.bytes(),
            copies.bytes()
        );
    }
}

#[test]
fn range_limits_who_hears() {
    let (env, mut fk) = fleet(KnowledgeMode::Shared, Some(5));
    let mut obs = FleetObs::default();
    env.observe(&mut obs);
    fk.observe(&obs);
    fk.share(0, &obs.positions, &obs.active);
    assert_eq!(fk.view(0).state(19), CellState::Unknown, "out of range");
    assert_eq!(fk.traffic().cells_delivered, 0);
}

#[test]
fn local_and_full_modes() {
    let (env, mut fk) = fleet(KnowledgeMode::Local, None);
    let mut obs = FleetObs::default();
    env.observe(&mut obs);
    fk.observe(&obs);
    fk.share(0, &obs.positions, &obs.active);
    assert_eq!(fk.view(0).state(19), CellState::Unknown);
    assert_eq!(fk.traffic(), Traffic::default());
    let (_, mut full) = fleet(KnowledgeMode::Full, None);
    assert_eq!(full.view(1).state(0), CellState::Blocked);
    full.report(
        3,
        &[Delta {
            cell: 5,
            blocked: true,
        }],
    );
    assert_eq!(full.take_changes(0), vec![5]);
    assert_eq!(full.take_changes(1), vec![5]);
}
