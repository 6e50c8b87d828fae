//! Joint actions against the execution they will meet: under `simultaneous` execution,
//! with robots failing to move at random or frozen, no planner's joint action makes two
//! robots collide; under `block_both` neither the hybrid nor PIBT proposes a move the
//! executor refuses.
//! Episodes run as `chs bench` runs them; the hybrid on the fixed net (`FixedNet`), so
//! these need no ONNX Runtime.

use chs::bench::{run_episode, Disturbances};
use chs::catalog::PolicyKind;
use chs::learned::{FixedNet, PolicyNet};
use chs::maps::Instance;
use chs::sim::{CollisionSystem, EpisodeMetrics, SimConfig};
use std::sync::Arc;

fn episode(
    kind: PolicyKind,
    collision: CollisionSystem,
    delay: f64,
    freeze: usize,
    seed: u64,
) -> EpisodeMetrics {
    let inst = Instance::random(40, 0.3, 64, seed).unwrap();
    let sim = SimConfig {
        collision,
        max_steps: 320,
        seed,
        ..SimConfig::default()
    };
    let world = Disturbances {
        delay,
        freeze,
        ..Default::default()
    };
    let net: Arc<dyn PolicyNet> = Arc::new(FixedNet::shipped_shape());
    let (metrics, ..) = run_episode(
        &inst,
        sim,
        kind,
        Default::default(),
        world,
        Some(net),
        Default::default(),
    )
    .unwrap();
    metrics
}

#[test]
fn no_collision_under_simultaneous_execution_with_delays() {
    for kind in [PolicyKind::Chs, PolicyKind::Pibt] {
        for (delay, freeze) in [(0.0, 0), (0.1, 0), (0.3, 0), (0.0, 4)] {
            for seed in 0..2 {
                let m = episode(kind, CollisionSystem::Simultaneous, delay, freeze, seed);
                assert_eq!(
                    m.collisions, 0,
                    "{kind:?}, delay {delay}, freeze {freeze}, seed {seed}: {m:?}"
                );
                if delay > 0.0 {
                    assert!(
                        m.failed_moves > 0,
                        "{kind:?}, delay {delay}: no move failed"
                    );
                }
            }
        }
    }
}

/// The counter sees what an unshielded planner does: D* Lite alone sends robots into one
/// cell (under `priority` the simulator refuses the later ones; real robots collide).
#[test]
fn collisions_are_counted_where_they_happen() {
    let m = episode(PolicyKind::Dstar, CollisionSystem::Simultaneous, 0.0, 0, 0);
    assert!(m.collisions > 0, "{m:?}");
    let m = episode(PolicyKind::Dstar, CollisionSystem::Priority, 0.0, 0, 0);
    assert_eq!(m.collisions, 0, "{m:?}");
}

#[test]
fn pibt_still_solves_under_simultaneous_execution() {
    let solved = (0..4)
        .filter(|&s| episode(PolicyKind::Pibt, CollisionSystem::Simultaneous, 0.0, 0, s).csr == 1.0)
        .count();
    assert!(solved >= 3, "{solved} of 4");
}

#[test]
fn no_planner_proposes_what_block_both_refuses() {
    for kind in [PolicyKind::Chs, PolicyKind::Pibt] {
        for seed in 0..2 {
            let m = episode(kind, CollisionSystem::BlockBoth, 0.0, 0, seed);
            assert_eq!(m.blocked_moves, 0, "{kind:?}, seed {seed}: {m:?}");
        }
    }
}
