//! `chs dataset`: expert demonstrations for the learned policy.
//!
//! Episodes on the paper's training distribution (64x64 random maps, 15-45 % obstacles, 64
//! agents, 512 steps) plus mazes and warehouse floors. The expert is full-information and
//! collision-free (LaCAM, executed atomically); each agent's steps are encoded with
//! [`crate::learned::encode`] exactly as the served policy will see them and written as
//! sequences to `.npz` shards with a `manifest.json` (format in `training/README.md`).
//! Steps where the agent sees more than 4 other agents, where CHS hands control to the
//! policy, are marked in `crowded` and up-weighted in `weights`.
//!
//! The second teacher is the fleet's own stalls (issue 34, [`Teacher::Stalls`]): the
//! hybrid drives the fleet with arrived robots staying, and only the steps where its
//! never-stuck fallback moves an agent are written, one sequence per agent and stall,
//! labelled with the fallback's move. Those are the states where the planner alone fails
//! and the data a stall-breaker learns from (as MAPF-GPT-DDG fine-tunes on its failures).

use crate::fleet::FleetPolicy;
use crate::fleet::PolicySetup;
use crate::grid::Action;
use crate::hybrid::{HybridConfig, Reason};
use crate::knowledge::{FleetKnowledge, KnowledgeMode, ShareConfig};
use crate::learned::encode::{encode_agent, EncodeConfig, SCALARS};
use crate::maps::{maze, place_agents, random_grid, warehouse, Instance, WarehouseSpec};
use crate::sim::{CollisionSystem, Env, FleetObs, OnTarget, SimConfig};
use ndarray::{Array2, Array3, Array5};
use rand::{Rng, SeedableRng};
use serde::Serialize;
use std::path::PathBuf;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;

/// Who drives the episodes and labels their steps.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
pub enum Teacher {
    /// Full-information LaCAM drives every agent, and every step is a sample.
    #[default]
    Lacam,
    /// The hybrid drives with arrived robots staying (`nothing`) under `collision`; the
    /// samples are the steps where the never-stuck fallback moves an agent.
    Stalls,
}

/// What `chs dataset` generates.
#[derive(Clone, Debug, Serialize)]
pub struct DatasetSpec {
    pub teacher: Teacher,
    /// The executor of [`Teacher::Stalls`]'s episodes (LaCAM's are `soft`).
    pub collision: CollisionSystem,
    /// The network the hybrid is built with under [`Teacher::Stalls`] (its crowd rule is
    /// the planner, so it does not decide; the hybrid needs one to be built).
    #[serde(skip)]
    pub net: Option<std::sync::Arc<dyn crate::learned::PolicyNet>>,
    pub out: PathBuf,
    pub episodes: usize,
    pub first_seed: u64,
    pub size: u32,
    pub density_min: f64,
    pub density_max: f64,
    pub agents: usize,
    pub max_steps: u32,
    /// Sequence length T: an agent's first T steps of an episode.
    pub seq_len: usize,
    pub encode: EncodeConfig,
    pub obs_radius: u32,
    /// Percent of episodes on mazes and on warehouse floors (the rest: random maps).
    pub maze_percent: u32,
    pub warehouse_percent: u32,
    /// Loss weight of a crowded step (more than 4 other agents in view); 1 elsewhere.
    pub crowd_weight: f32,
    pub episodes_per_shard: usize,
    pub threads: usize,
    /// DAgger: when set, the student (this learned policy) drives and the expert labels
    /// what it should have done from wherever the student took the fleet.
    #[serde(skip)]
    pub student: Option<std::sync::Arc<dyn crate::learned::PolicyNet>>,
    /// Path of the student model, for the manifest.
    pub student_path: Option<PathBuf>,
    /// DAgger's beta: the probability, per step, that the expert drives instead.
    pub beta: f64,
}

/// Totals written to the manifest.
#[derive(Clone, Debug, Default, Serialize)]
pub struct DatasetStats {
    pub episodes: usize,
    pub skipped_instances: usize,
    pub sequences: usize,
    pub valid_steps: usize,
    pub crowded_steps: usize,
    pub expert_arrivals: usize,
    pub expert_agents: usize,
    pub shards: usize,
    pub kinds: [usize; 3],
}

/// One agent's sequence.
#[derive(Default)]
struct Seq {
    obs: Vec<u8>,
    scalars: Vec<f32>,
    actions: Vec<u8>,
    crowded: Vec<u8>,
}

struct EpisodeData {
    seqs: Vec<Seq>,
    arrivals: usize,
    kind: usize,
    /// The fleet's size (the expert's `seqs` hold one per agent, the stalls' one per
    /// stall).
    agents: usize,
}

/// Why a dataset cannot be written: a setting out of its range, the engine refusing an
/// instance or the expert, the student's inference, or the file system.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    /// A setting (a flag) out of its range, or a file that cannot be written; the message
    /// names it.
    #[error("{0}")]
    Setting(String),
    #[error(transparent)]
    Map(#[from] crate::maps::MapError),
    #[error(transparent)]
    Sim(#[from] crate::sim::SimError),
    #[error(transparent)]
    Fleet(#[from] crate::fleet::FleetError),
    #[error(transparent)]
    Knowledge(#[from] crate::knowledge::KnowledgeError),
    #[error(transparent)]
    Policy(#[from] crate::learned::PolicyError),
    #[error(transparent)]
    Window(#[from] crate::learned::encode::BadWindow),
}

impl From<String> for DatasetError {
    fn from(s: String) -> Self {
        DatasetError::Setting(s)
    }
}

impl From<&str> for DatasetError {
    fn from(s: &str) -> Self {
        DatasetError::Setting(s.to_string())
    }
}

/// The map of episode `seed`: a random map, a maze or a warehouse floor.
fn episode_instance(spec: &DatasetSpec, seed: u64) -> Result<(Instance, usize), DatasetError> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed ^ 0xda7a);
    let pick = rng.random_range(0..100);
    let (grid, kind) = if pick < spec.maze_percent {
        (
            maze(spec.size, spec.size, rng.random_range(1..=3), 1, seed)?,
            1,
        )
    } else if pick < spec.maze_percent + spec.warehouse_percent {
        let ws = WarehouseSpec {
            block_rows: (spec.size.saturating_sub(6) + 2) / 4,
            block_cols: (spec.size.saturating_sub(6) + 2) / 10,
            shelf_width: 8,
            shelf_height: 2,
            aisle: 2,
            margin: 3,
        };
        (warehouse(&ws)?, 2)
    } else {
        let d = spec.density_min + rng.random::<f64>() * (spec.density_max - spec.density_min);
        (random_grid(spec.size, spec.size, d, seed)?, 0)
    };
    let (starts, goals) = place_agents(&grid, spec.agents, seed)?;
    Ok((
        Instance {
            grid,
            starts,
            goals,
        },
        kind,
    ))
}

fn run_episode(spec: &DatasetSpec, seed: u64) -> Result<EpisodeData, DatasetError> {
    match spec.teacher {
        Teacher::Lacam => run_expert_episode(spec, seed),
        Teacher::Stalls => {
            let (inst, kind) = episode_instance(spec, seed)?;
            run_stall_episode(spec, &inst, kind, seed)
        }
    }
}

/// An episode driven by the hybrid, arrived robots staying: each agent's stretches of
/// steps moved by the never-stuck fallback, cut at `seq_len`, each its own sequence.
fn run_stall_episode(
    spec: &DatasetSpec,
    inst: &Instance,
    kind: usize,
    seed: u64,
) -> Result<EpisodeData, DatasetError> {
    let n = inst.agents();
    let (mut env, setup, mut knowledge) =
        episode_world(spec, inst, seed, OnTarget::Nothing, spec.collision)?;
    let net = spec
        .net
        .clone()
        .ok_or("the stalls teacher needs the hybrid's model (--model)")?;
    let mut hybrid =
        crate::catalog::hybrid(&setup, net, HybridConfig::default()).map_err(|e| e.to_string())?;
    let mut obs = FleetObs::default();
    let mut open: Vec<Option<Seq>> = (0..n).map(|_| None).collect();
    let mut seqs = Vec::new();
    let mut actions = Vec::new();
    let mut enc = Encoder::new(spec);
    while !env.is_done() {
        env.observe(&mut obs);
        knowledge.observe(&obs);
        knowledge.share(obs.step, &obs.positions, &obs.active);
        hybrid.act(&obs, &mut actions);
        for i in 0..n {
            let stalled = obs.active[i]
                && hybrid
                    .decisions()
                    .get(i)
                    .is_some_and(|d| d.reason == Reason::Stall);
            if !stalled {
                seqs.extend(open[i].take());
                continue;
            }
            let s = open[i].get_or_insert_with(Seq::default);
            enc.push(s, &knowledge, &obs, i, inst.starts[i], actions[i]);
            if s.actions.len() >= spec.seq_len {
                seqs.extend(open[i].take());
            }
        }
        env.step(&actions);
    }
    seqs.extend(open.into_iter().flatten());
    Ok(EpisodeData::of(&env, seqs, kind, n))
}

/// The simulator of an episode, the setup its driver is built from (shared knowledge,
/// shared every step) and the knowledge the samples are encoded from.
fn episode_world<'a>(
    spec: &DatasetSpec,
    inst: &'a Instance,
    seed: u64,
    on_target: OnTarget,
    collision: CollisionSystem,
) -> Result<(Env, PolicySetup<'a>, FleetKnowledge), DatasetError> {
    let sim = SimConfig {
        obs_radius: spec.obs_radius,
        on_target,
        collision,
        max_steps: spec.max_steps,
        seed,
    };
    let env = Env::new(inst, sim)?;
    let setup = PolicySetup {
        dims: inst.grid.dims(),
        collision,
        on_target,
        agents: inst.agents(),
        share: ShareConfig {
            mode: KnowledgeMode::Shared,
            period: 1,
            range: None,
        },
        known: Some(&inst.grid),
        seed,
    };
    let knowledge = FleetKnowledge::new(setup.share, setup.dims, inst.agents(), None)?;
    Ok((env, setup, knowledge))
}

impl EpisodeData {
    /// The episode's sequences, with the arrivals of the finished `env`.
    fn of(env: &Env, seqs: Vec<Seq>, kind: usize, agents: usize) -> EpisodeData {
        EpisodeData {
            seqs,
            arrivals: (env.metrics().isr * agents as f64).round() as usize,
            kind,
            agents,
        }
    }
}

/// Encodes an agent's step and appends it to a sequence (its buffers reused).
struct Encoder<'a> {
    spec: &'a DatasetSpec,
    buf: Vec<u8>,
    scalars: [f32; SCALARS],
}

impl<'a> Encoder<'a> {
    fn new(spec: &'a DatasetSpec) -> Self {
        Encoder {
            spec,
            buf: vec![0u8; spec.encode.obs_len()],
            scalars: [0f32; SCALARS],
        }
    }

    /// Agent `i`'s encoded observation, `action` and whether it was crowded (more than 4
    /// other agents in view), appended to `s`.
    fn push(
        &mut self,
        s: &mut Seq,
        knowledge: &FleetKnowledge,
        obs: &FleetObs,
        i: usize,
        start: crate::grid::Cell,
        action: Action,
    ) {
        let spec = self.spec;
        encode_agent(
            &spec.encode,
            knowledge,
            obs,
            i,
            start,
            &mut self.buf,
            &mut self.scalars,
        );
        let r = spec.obs_radius as i64;
        let others = obs.agent_window(i).iter().map(|&b| b as i64).sum::<i64>() - 1;
        debug_assert!(others >= 0 && others <= (2 * r + 1) * (2 * r + 1));
        s.obs.extend_from_slice(&self.buf);
        s.scalars.extend_from_slice(&self.scalars);
        s.actions.push(action.index());
        s.crowded.push(u8::from(others > 4));
    }
}

/// An episode driven by full-information LaCAM (or by the DAgger student), every step of
/// every agent a sample.
fn run_expert_episode(spec: &DatasetSpec, seed: u64) -> Result<EpisodeData, DatasetError> {
    let (inst, kind) = episode_instance(spec, seed)?;
    let (mut env, setup, mut knowledge) =
        episode_world(spec, &inst, seed, OnTarget::Finish, CollisionSystem::Soft)?;
    let mut expert = crate::catalog::expert(&setup).map_err(|e| e.to_string())?;
    let mut enc = Encoder::new(spec);
    let mut obs = FleetObs::default();
    let n = inst.agents();
    let mut student = spec.student.as_ref().map(|m| {
        crate::learned::brain::Brain::new(
            m.clone(),
            spec.encode.obstacles,
            crate::learned::brain::Sampling::Argmax,
            seed,
            n,
        )
    });
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed ^ 0xda66e5);
    let mut seqs: Vec<Seq> = (0..n).map(|_| Seq::default()).collect();
    while !env.is_done() {
        env.observe(&mut obs);
        knowledge.observe(&obs);
        knowledge.share(obs.step, &obs.positions, &obs.active);
        let next = expert.next_cells(&obs);
        record_step(&mut enc, &knowledge, &obs, &inst.starts, &next, &mut seqs);
        let expert_drives = student.is_none() || rng.random_bool(spec.beta);
        let mut actions: Vec<Action> = (0..n)
            .map(|i| Action::between(obs.positions[i], next[i]).unwrap_or(Action::Wait))
            .collect();
        if let Some(brain) = student.as_mut() {
            // The student's GRU state must follow every step, whoever drives.
            let live: Vec<usize> = (0..n).filter(|&i| obs.active[i]).collect();
            let out = brain
                .decide(&knowledge, &obs, &live)
                .map_err(|e| e.to_string())?;
            if !expert_drives {
                for (k, &i) in live.iter().enumerate() {
                    actions[i] = out[k].0;
                }
            }
        }
        env.step(&actions);
    }
    Ok(EpisodeData::of(&env, seqs, kind, n))
}

/// Appends one step to each active agent's sequence (until it is full): its encoded
/// observation, the expert's action and whether it was crowded.
fn record_step(
    enc: &mut Encoder<'_>,
    knowledge: &FleetKnowledge,
    obs: &FleetObs,
    starts: &[crate::grid::Cell],
    next: &[crate::grid::Cell],
    seqs: &mut [Seq],
) {
    for i in 0..obs.len() {
        if !obs.active[i] || seqs[i].actions.len() >= enc.spec.seq_len {
            continue;
        }
        let action = Action::between(obs.positions[i], next[i]).unwrap_or(Action::Wait);
        enc.push(&mut seqs[i], knowledge, obs, i, starts[i], action);
    }
}

fn write_shard(spec: &DatasetSpec, index: usize, eps: &[EpisodeData]) -> Result<(), DatasetError> {
    let seqs: Vec<&Seq> = eps
        .iter()
        .flat_map(|e| e.seqs.iter())
        .filter(|s| !s.actions.is_empty())
        .collect();
    let (n, t, w) = (seqs.len(), spec.seq_len, spec.encode.window);
    let olen = spec.encode.obs_len();
    let mut obs = Array5::<u8>::zeros((n, t, 3, w, w));
    let mut scalars = Array3::<f32>::zeros((n, t, SCALARS));
    let mut actions = Array2::<u8>::zeros((n, t));
    let mut mask = Array2::<u8>::zeros((n, t));
    let mut resets = Array2::<u8>::zeros((n, t));
    let mut crowded = Array2::<u8>::zeros((n, t));
    let mut weights = Array2::<f32>::zeros((n, t));
    {
        let o = obs.as_slice_mut().expect("standard layout");
        let sc = scalars.as_slice_mut().expect("standard layout");
        for (k, s) in seqs.iter().enumerate() {
            let len = s.actions.len();
            o[k * t * olen..k * t * olen + len * olen].copy_from_slice(&s.obs);
            sc[k * t * SCALARS..k * t * SCALARS + len * SCALARS].copy_from_slice(&s.scalars);
            for j in 0..len {
                actions[[k, j]] = s.actions[j];
                mask[[k, j]] = 1;
                crowded[[k, j]] = s.crowded[j];
                weights[[k, j]] = if s.crowded[j] != 0 {
                    spec.crowd_weight
                } else {
                    1.0
                };
            }
            resets[[k, 0]] = 1;
        }
    }
    let path = spec.out.join(format!("shard-{index:04}.npz"));
    let file = std::fs::File::create(&path)
        .map_err(|e| format!("cannot create {}: {e}", path.display()))?;
    let mut npz = ndarray_npy::NpzWriter::new_compressed(file);
    let err = |e: ndarray_npy::WriteNpzError| format!("cannot write {}: {e}", path.display());
    npz.add_array("obs", &obs).map_err(err)?;
    npz.add_array("scalars", &scalars).map_err(err)?;
    npz.add_array("actions", &actions).map_err(err)?;
    npz.add_array("mask", &mask).map_err(err)?;
    npz.add_array("resets", &resets).map_err(err)?;
    npz.add_array("crowded", &crowded).map_err(err)?;
    npz.add_array("weights", &weights).map_err(err)?;
    npz.finish().map_err(err)?;
    Ok(())
}

/// Generates the data set; `progress(done, total)` after each episode.
pub fn generate(
    spec: &DatasetSpec,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<DatasetStats, DatasetError> {
    validate(spec)?;
    std::fs::create_dir_all(&spec.out)
        .map_err(|e| format!("cannot create {}: {e}", spec.out.display()))?;
    let mut stats = DatasetStats::default();
    let done = AtomicUsize::new(0);
    let mut seed = spec.first_seed;
    let mut shard = 0;
    while stats.episodes < spec.episodes {
        let want = spec.episodes_per_shard.min(spec.episodes - stats.episodes);
        // Draw seeds for this shard; instances that cannot hold the fleet are skipped.
        let seeds: Vec<u64> = (seed..seed + want as u64 * 2).collect();
        seed += want as u64 * 2;
        let mut eps = Vec::new();
        for r in run_episodes(spec, &seeds, &done, progress) {
            match r {
                Ok(e) if eps.len() < want => eps.push(e),
                Ok(_) => {}
                Err(_) => stats.skipped_instances += 1,
            }
        }
        if eps.is_empty() {
            return Err("no instance could hold the fleet: lower --agents or the densities".into());
        }
        stats.add(&eps);
        write_shard(spec, shard, &eps)?;
        shard += 1;
        stats.shards = shard;
    }
    write_manifest(spec, &stats)?;
    Ok(stats)
}

/// The specification's ranges, before anything is written.
fn validate(spec: &DatasetSpec) -> Result<(), DatasetError> {
    spec.encode.validate()?;
    if !(0.0..1.0).contains(&spec.density_min)
        || !(spec.density_min..1.0).contains(&spec.density_max)
    {
        return Err(format!(
            "densities must satisfy 0 <= min <= max < 1, got {}..{}",
            spec.density_min, spec.density_max
        )
        .into());
    }
    if spec.episodes == 0 || spec.agents == 0 || spec.seq_len == 0 || spec.episodes_per_shard == 0 {
        return Err(
            "episodes, agents, sequence length and episodes per shard must be positive".into(),
        );
    }
    if spec.maze_percent + spec.warehouse_percent > 100 {
        return Err("maze and warehouse percentages add up to more than 100".into());
    }
    Ok(())
}

/// One episode per seed on `spec.threads` threads, in the seeds' order.
fn run_episodes(
    spec: &DatasetSpec,
    seeds: &[u64],
    done: &AtomicUsize,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Vec<Result<EpisodeData, DatasetError>> {
    let results: Mutex<Vec<Option<Result<EpisodeData, DatasetError>>>> =
        Mutex::new((0..seeds.len()).map(|_| None).collect());
    let next = AtomicUsize::new(0);
    std::thread::scope(|scope| {
        for _ in 0..spec.threads.max(1) {
            scope.spawn(|| loop {
                let k = next.fetch_add(1, Ordering::Relaxed);
                let Some(&s) = seeds.get(k) else { break };
                let r = run_episode(spec, s);
                results.lock().expect("no panics while holding the lock")[k] = Some(r);
                progress(done.fetch_add(1, Ordering::Relaxed) + 1, spec.episodes * 2);
            });
        }
    });
    results
        .into_inner()
        .expect("joined")
        .into_iter()
        .flatten()
        .collect()
}

impl DatasetStats {
    /// Counts a shard's episodes.
    fn add(&mut self, eps: &[EpisodeData]) {
        for e in eps {
            self.episodes += 1;
            self.kinds[e.kind] += 1;
            self.expert_arrivals += e.arrivals;
            self.expert_agents += e.agents;
            for s in &e.seqs {
                if !s.actions.is_empty() {
                    self.sequences += 1;
                }
                self.valid_steps += s.actions.len();
                self.crowded_steps += s.crowded.iter().filter(|c| **c != 0).count();
            }
        }
    }
}

/// `manifest.json`: what the shards hold and how they were made.
fn write_manifest(spec: &DatasetSpec, stats: &DatasetStats) -> Result<(), DatasetError> {
    let manifest = serde_json::json!({
        "format": "chs-expert-sequences",
        "version": 1,
        "command": std::env::args().collect::<Vec<_>>().join(" "),
        "expert": match spec.teacher {
            Teacher::Lacam => "lacam (full information, executed atomically, soft collisions)".to_string(),
            Teacher::Stalls => format!("stalls: the never-stuck fallback's moves in the hybrid's episodes (arrived robots staying, {:?} collisions)", spec.collision),
        },
        "dagger": spec.student_path.as_ref().map(|p| serde_json::json!({"student": p, "beta": spec.beta})),
        "spec": spec,
        "window": spec.encode.window,
        "channels": ["obstacles", "agents", "goal"],
        "scalars": ["x", "y", "tx", "ty"],
        "stats": stats,
        "kinds": ["random", "maze", "warehouse"],
        "arrays": {
            "obs": "uint8 [N, T, 3, W, W]", "scalars": "float32 [N, T, 4]", "actions": "uint8 [N, T]",
            "mask": "uint8 [N, T]", "resets": "uint8 [N, T]", "crowded": "uint8 [N, T] (more than 4 other agents in view)",
            "weights": "float32 [N, T] (crowd_weight where crowded, else 1)"
        },
    });
    let mpath = spec.out.join("manifest.json");
    std::fs::write(
        &mpath,
        serde_json::to_string_pretty(&manifest).map_err(|e| e.to_string())?,
    )
    .map_err(|e| format!("cannot write {}: {e}", mpath.display()))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grid::Cell;
    use crate::learned::FixedNet;
    use crate::maps::parse_ascii;

    fn spec(teacher: Teacher) -> DatasetSpec {
        DatasetSpec {
            teacher,
            collision: CollisionSystem::Priority,
            net: Some(std::sync::Arc::new(FixedNet::shipped_shape())),
            out: PathBuf::new(),
            episodes: 1,
            first_seed: 0,
            size: 16,
            density_min: 0.2,
            density_max: 0.2,
            agents: 2,
            max_steps: 200,
            seq_len: 32,
            encode: EncodeConfig::default(),
            obs_radius: 2,
            maze_percent: 0,
            warehouse_percent: 0,
            crowd_weight: 3.0,
            episodes_per_shard: 1,
            threads: 1,
            student: None,
            student_path: None,
            beta: 0.3,
        }
    }

    /// Two robots whose goals lie one behind the other in a dead end, the robot for the
    /// inner goal arriving second: only the fallback gets it in, and only its steps are
    /// written, each labelled with the move the fallback made.
    #[test]
    fn the_stalls_teacher_writes_the_fallback_s_steps_only() {
        let grid = parse_ascii("......\n@@@.@@\n@@@.@@\n@@@.@@").unwrap();
        let inst = Instance {
            grid,
            starts: vec![Cell::new(0, 2), Cell::new(0, 0)],
            goals: vec![Cell::new(1, 3), Cell::new(3, 3)],
        };
        for collision in [CollisionSystem::Priority, CollisionSystem::Simultaneous] {
            let spec = DatasetSpec {
                collision,
                ..spec(Teacher::Stalls)
            };
            let ep = run_stall_episode(&spec, &inst, 0, 3).unwrap();
            assert_eq!(ep.arrivals, 2, "{collision:?}: both robots on their goals");
            assert!(!ep.seqs.is_empty(), "{collision:?}: the fallback's steps");
            let steps: usize = ep.seqs.iter().map(|s| s.actions.len()).sum();
            assert!(
                steps < 200,
                "{collision:?}: not every step is the fallback's"
            );
            assert!(
                ep.seqs.iter().flat_map(|s| &s.actions).any(|&a| a != 0),
                "{collision:?}: the fallback moves someone"
            );
            for s in &ep.seqs {
                assert!(s.actions.len() <= spec.seq_len);
                assert_eq!(s.obs.len(), s.actions.len() * spec.encode.obs_len());
                assert_eq!(s.scalars.len(), s.actions.len() * SCALARS);
            }
        }
    }

    #[test]
    fn the_stalls_teacher_needs_a_model() {
        let spec = DatasetSpec {
            net: None,
            ..spec(Teacher::Stalls)
        };
        let grid = parse_ascii("....\n....").unwrap();
        let inst = Instance {
            grid,
            starts: vec![Cell::new(0, 0)],
            goals: vec![Cell::new(1, 3)],
        };
        let err = run_stall_episode(&spec, &inst, 0, 1)
            .err()
            .expect("refused");
        assert!(err.to_string().contains("--model"), "{err}");
    }
}
