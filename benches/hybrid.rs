//! One full `chs` step for 128 agents on 40x40 at 30 % (observation fusion, D* Lite
//! updates, the ranking and its contraflow tables, policy inference for the agents that
//! need it when the network is in the loop, conflict resolution), the default (no
//! network) and its variants (the network in the loop and which agents go through it,
//! hidden-state upkeep, swap, flow). Uses
//! the shipped int8 policy (`SHIPPED_MODEL`; the tiny test model when it is missing), and
//! for the `*_float32` variants the float32 export it was made from.
//! Run: `cargo bench --bench hybrid`.

use chs::fleet::PolicySetup;
use chs::grid::Action;
use chs::hybrid::{CrowdPolicy, HiddenUpkeep, Hybrid, HybridConfig};
use chs::knowledge::ShareConfig;
use chs::learned::onnx::{LoadOptions, PolicyModel};
use chs::maps::Instance;
use chs::sim::{CollisionSystem, Env, FleetObs, SimConfig};
use criterion::{criterion_group, criterion_main, Criterion};
use std::sync::Arc;
use std::time::Duration;

fn model(name: &str) -> Arc<PolicyModel> {
    let root = env!("CARGO_MANIFEST_DIR");
    let shipped = format!("{root}/{name}");
    let path = if std::path::Path::new(&shipped).exists() {
        shipped
    } else {
        format!("{root}/tests/fixtures/tiny_policy.onnx")
    };
    eprintln!("model: {path}");
    Arc::new(PolicyModel::load(path.as_ref(), &LoadOptions::default()).expect("model loads"))
}

fn step(c: &mut Criterion) {
    let m = model(chs::learned::onnx::SHIPPED_MODEL);
    let float32 = model("models/epom.onnx");
    let mut group = c.benchmark_group("chs_step");
    group
        .sample_size(30)
        .measurement_time(Duration::from_secs(4))
        .warm_up_time(Duration::from_millis(500));
    // The network in the loop: the default with the learned policy breaking the ties.
    let learned = HybridConfig {
        crowd_policy: CrowdPolicy::Learned,
        ..Default::default()
    };
    let variants = [
        // The shipped default: no network, the planner's moves ranked by progress, ties
        // drawn uniformly.
        ("default", HybridConfig::default()),
        // The network in the loop: the int8 model, only agents with a tied best option
        // through it, their state advanced on demand (the default until 2026-12-22).
        ("learned", learned),
        // The same with the float32 model.
        ("learned_float32", learned),
        (
            // Every agent in policy mode through the network (the default before
            // 2026-12-21), with the shipped int8 model and with the float32 one.
            "learned_every_crowded",
            HybridConfig {
                network_ties_only: false,
                ..learned
            },
        ),
        (
            "learned_every_crowded_float32",
            HybridConfig {
                network_ties_only: false,
                ..learned
            },
        ),
        (
            "learned_all",
            HybridConfig {
                upkeep: HiddenUpkeep::All,
                ..learned
            },
        ),
        (
            "no_swap",
            HybridConfig {
                swap: false,
                ..Default::default()
            },
        ),
        (
            "no_flow",
            HybridConfig {
                flow: 0.0,
                ..Default::default()
            },
        ),
    ];
    for (name, cfg) in variants {
        let m = if name.ends_with("float32") {
            float32.clone()
        } else {
            m.clone()
        };
        let inst = Instance::random(40, 0.3, 128, 5).unwrap();
        let setup = PolicySetup {
            dims: inst.grid.dims(),
            collision: CollisionSystem::Priority,
            on_target: chs::sim::OnTarget::Finish,
            agents: 128,
            share: ShareConfig::default(),
            known: Some(&inst.grid),
            seed: 5,
        };
        let mut env = Env::new(
            &inst,
            SimConfig {
                max_steps: 100_000,
                ..Default::default()
            },
        )
        .unwrap();
        let mut h = Hybrid::new(&setup, m.clone(), cfg).unwrap();
        let mut obs = FleetObs::default();
        let mut actions: Vec<Action> = Vec::new();
        // The episode goes on inside the benchmark: every iteration is one real step (with
        // the episode restarted when everyone has arrived).
        // The split is summed over every step the benchmark ran (all episodes).
        let mut done = Split::default();
        group.bench_function(format!("128_agents_40x40_30pct/{name}"), |b| {
            b.iter(|| {
                if env.is_done() {
                    done.add(&h.hybrid_stats());
                    env = Env::new(
                        &inst,
                        SimConfig {
                            max_steps: 100_000,
                            ..Default::default()
                        },
                    )
                    .unwrap();
                    h = Hybrid::new(&setup, m.clone(), cfg).unwrap();
                }
                env.observe(&mut obs);
                h.step(&obs, &mut actions).unwrap();
                env.step(&actions);
            })
        });
        done.add(&h.hybrid_stats());
        let t = &done;
        if t.steps == 0.0 {
            continue; // filtered out on the command line
        }
        let steps = t.steps;
        eprintln!(
            "split per step ({name}, {steps} steps): fuse {:.3} ms, switching + D* Lite {:.3} ms, ranking keys + flow tables {:.3} ms, policy {:.3} ms (ONNX Runtime {:.3} ms), resolve {:.3} ms; network agents per step {:.1}",
            t.fuse / steps,
            t.plan / steps,
            t.keys / steps,
            t.policy / steps,
            t.infer / steps,
            t.shield / steps,
            t.inferences / steps
        );
    }
    group.finish();
}

/// The hybrid's timing counters summed over several controllers (one per episode).
#[derive(Default)]
struct Split {
    steps: f64,
    fuse: f64,
    plan: f64,
    keys: f64,
    policy: f64,
    infer: f64,
    shield: f64,
    inferences: f64,
}

impl Split {
    fn add(&mut self, s: &chs::hybrid::HybridStats) {
        self.steps += s.steps as f64;
        self.fuse += s.fuse_ms;
        self.plan += s.plan_ms;
        self.keys += s.keys_ms;
        self.policy += s.policy_ms;
        self.infer += s.infer_ms;
        self.shield += s.shield_ms;
        self.inferences += s.policy_inferences as f64;
    }
}

criterion_group!(benches, step);
criterion_main!(benches);
