//! The units of work of a benchmark run: one job per (policy, map, agents, seed), and the
//! instance each job plays (its map, starts and goals, and the task stream of its
//! `restart` goals), built from the run's [`MapSource`].

use super::error::BenchError;
use super::spec::{BenchSpec, MapSource};
use crate::catalog::PolicyKind;
use crate::maps::{lorr_warehouse, place_agents, Instance, LorrSpec};
use crate::sim::TaskStream;

/// One unit of work: an instance and a policy.
#[derive(Clone, Debug)]
pub(super) struct Job {
    pub map: String,
    pub size: u32,
    pub density: f64,
    pub agents: usize,
    pub seed: u64,
    pub policy: PolicyKind,
}

pub(super) fn jobs(spec: &BenchSpec) -> Vec<Job> {
    let mut jobs = Vec::new();
    for &policy in &spec.policies {
        match &spec.source {
            MapSource::Random { sizes, densities } => {
                for &size in sizes {
                    for &density in densities {
                        for &agents in &spec.agents {
                            for s in 0..spec.seeds {
                                jobs.push(Job {
                                    map: format!("random-{size}"),
                                    size,
                                    density,
                                    agents,
                                    seed: spec.first_seed + s,
                                    policy,
                                });
                            }
                        }
                    }
                }
            }
            MapSource::File { name, grid, scen } => {
                let seeds = if scen.is_some() { 1 } else { spec.seeds };
                for &agents in &spec.agents {
                    for s in 0..seeds {
                        jobs.push(Job {
                            map: name.clone(),
                            size: grid.dims().width.max(grid.dims().height),
                            density: grid.density(),
                            agents,
                            seed: spec.first_seed + s,
                            policy,
                        });
                    }
                }
            }
            MapSource::Pools { name, map } => {
                let d = map.grid.dims();
                for &agents in &spec.agents {
                    for s in 0..spec.seeds {
                        jobs.push(Job {
                            map: name.clone(),
                            size: d.width.max(d.height),
                            density: map.grid.density(),
                            agents,
                            seed: spec.first_seed + s,
                            policy,
                        });
                    }
                }
            }
            MapSource::Lorr(l) => {
                // The density of the spec's own floor names the cell (the seed moves only
                // stations and, with `missing`, racks).
                let density = lorr_warehouse(l).map_or(0.0, |f| f.grid.density());
                for &agents in &spec.agents {
                    for s in 0..spec.seeds {
                        jobs.push(Job {
                            map: format!("lorr-{}x{}", l.height, l.width),
                            size: l.width.max(l.height),
                            density,
                            agents,
                            seed: spec.first_seed + s,
                            policy,
                        });
                    }
                }
            }
        }
    }
    jobs
}

/// A job's instance and the task stream its `restart` goals come from.
pub(super) fn instance(spec: &BenchSpec, job: &Job) -> Result<(Instance, TaskStream), BenchError> {
    let inst = match &spec.source {
        MapSource::Random { .. } => Instance::random(job.size, job.density, job.agents, job.seed)?,
        MapSource::File { grid, scen, .. } => {
            let (starts, goals) = match scen {
                Some(entries) => {
                    if entries.len() < job.agents {
                        return Err(BenchError::Setting(format!(
                            "the scenario has {} agents, {} asked for",
                            entries.len(),
                            job.agents
                        )));
                    }
                    entries[..job.agents]
                        .iter()
                        .map(|e| (e.start, e.goal))
                        .unzip()
                }
                None => place_agents(grid, job.agents, job.seed)?,
            };
            Instance {
                grid: grid.clone(),
                starts,
                goals,
            }
        }
        MapSource::Pools { map, .. } => {
            let (starts, goals) = map.place(job.agents, job.seed)?;
            let inst = Instance {
                grid: map.grid.clone(),
                starts,
                goals,
            };
            let tasks = if map.targets.is_empty() {
                TaskStream::Component
            } else {
                TaskStream::pool(&inst.grid, &map.targets)?
            };
            return Ok((inst, tasks));
        }
        MapSource::Lorr(l) => {
            let floor = lorr_warehouse(&LorrSpec {
                seed: job.seed,
                ..l.clone()
            })?;
            let (starts, goals) = floor.place(job.agents, job.seed)?;
            let tasks = TaskStream::errands(&floor.grid, &floor.shelves, &floor.stations)?;
            let inst = Instance {
                grid: floor.grid,
                starts,
                goals,
            };
            return Ok((inst, tasks));
        }
    };
    Ok((inst, TaskStream::Component))
}
