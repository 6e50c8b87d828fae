//! One simulator step (observe + step) and one `dstar` fleet step with 128 agents on
//! 40x40 (30 %) and 1,024 agents on 128x128 (20 %). Run: `cargo bench --bench simulator`.

use chs::fleet::{DStarPolicy, FleetPolicy, PolicySetup};
use chs::grid::Action;
use chs::knowledge::ShareConfig;
use chs::maps::Instance;
use chs::sim::{CollisionSystem, Env, FleetObs, SimConfig};
use criterion::{criterion_group, criterion_main, BatchSize, Criterion};
use std::time::Duration;

fn warmed(size: u32, density: f64, agents: usize) -> (Env, DStarPolicy, FleetObs, Vec<Action>) {
    let inst = Instance::random(size, density, agents, 3).unwrap();
    let mut env = Env::new(
        &inst,
        SimConfig {
            max_steps: 10_000,
            ..Default::default()
        },
    )
    .unwrap();
    let setup = PolicySetup {
        dims: inst.grid.dims(),
        collision: CollisionSystem::Priority,
        on_target: chs::sim::OnTarget::Finish,
        agents,
        share: ShareConfig::default(),
        known: Some(&inst.grid),
        seed: 3,
    };
    let mut pol = DStarPolicy::new(&setup).unwrap();
    let mut obs = FleetObs::default();
    let mut actions = Vec::new();
    // Ten steps in: the map is partly known and every agent has searched once.
    for _ in 0..10 {
        env.observe(&mut obs);
        pol.act(&obs, &mut actions);
        env.step(&actions);
    }
    env.observe(&mut obs);
    pol.act(&obs.clone(), &mut actions);
    (env, pol, obs, actions)
}

fn steps(c: &mut Criterion) {
    let mut group = c.benchmark_group("step");
    group
        .sample_size(20)
        .measurement_time(Duration::from_secs(3))
        .warm_up_time(Duration::from_millis(500));
    for (size, density, agents) in [(40u32, 0.3, 128usize), (128, 0.2, 1024)] {
        let (env, pol, obs, actions) = warmed(size, density, agents);
        group.bench_function(format!("sim_observe_step/{agents}"), |b| {
            b.iter_batched(
                || (env.clone(), FleetObs::default()),
                |(mut e, mut o)| {
                    e.observe(&mut o);
                    e.step(&actions)
                },
                BatchSize::LargeInput,
            )
        });
        group.bench_function(format!("dstar_fleet_act/{agents}"), |b| {
            b.iter_batched(
                || (pol.clone(), Vec::with_capacity(agents)),
                |(mut p, mut a)| {
                    p.act(&obs, &mut a);
                    a
                },
                BatchSize::LargeInput,
            )
        });
    }
    group.finish();
}

criterion_group!(benches, steps);
criterion_main!(benches);
