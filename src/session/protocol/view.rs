//! What a client reads of a session: its summary, its full state, the map as the fleet
//! knows it, the map's changes since a version, and its metrics. This file exists so that
//! every read-only view is in one place, built from the session's state and nothing else:
//! no view changes the session.

use super::convert::{hash_rows, known_char, mode_of, update_of};
use super::error::{Result, SessionError};
use super::session::{Session, PATH_CELLS};
use super::world::World;
use crate::knowledge::{CellState, KnowledgeMode};
use chs_api as api;

impl Session {
    pub fn summary(&self) -> api::SessionSummary {
        let dims = self.world.dims();
        api::SessionSummary {
            id: self.id,
            name: self.name.clone(),
            world: if self.is_simulated() {
                api::World::Simulated
            } else {
                api::World::External
            },
            width: dims.width,
            height: dims.height,
            agents: self.live_agents() as u32,
            arrived: (0..self.ids.len())
                .filter(|&i| !self.world.is_removed(i) && self.world.has_arrived(i))
                .count() as u32,
            step: self.world.step_count(),
            seq: self.seq(),
            map_version: self.map_version(),
            running: self.running,
            done: self.is_simulated() && self.world.is_done(),
            created_at: self.created_at,
        }
    }

    fn agent_state(&self, i: usize) -> api::AgentState {
        let d = self.decisions[i];
        let active = self.world.is_active(i);
        api::AgentState {
            id: self.ids[i].clone(),
            position: self.world.position(i).into(),
            goal: self.world.goal(i).into(),
            active,
            heading: self.heading(i),
            arrived: self.world.has_arrived(i),
            mode: d.map(|d| mode_of(d.reason).0),
            reason: d.map(|d| mode_of(d.reason).1),
            path: if active && i < self.hybrid.fleet().knowledge.agents() {
                self.hybrid
                    .fleet()
                    .path(i, PATH_CELLS)
                    .into_iter()
                    .map(api::Pos::from)
                    .collect()
            } else {
                Vec::new()
            },
        }
    }

    /// Every live agent, in slot order.
    pub(super) fn agent_states(&self) -> Vec<api::AgentState> {
        (0..self.ids.len())
            .filter(|&i| !self.world.is_removed(i))
            .map(|i| self.agent_state(i))
            .collect()
    }

    pub fn state(&self) -> api::SessionState {
        api::SessionState {
            session: self.summary(),
            config: self.config.clone(),
            agents: self.agent_states(),
        }
    }

    /// The map as the fleet knows it: the shared map, the full map, or (local knowledge)
    /// what any agent has seen, blocked winning over free.
    fn known_rows(&self) -> Vec<String> {
        let k = &self.hybrid.fleet().knowledge;
        let dims = self.world.dims();
        let state = |c: u32| -> CellState {
            match k.config().mode {
                KnowledgeMode::Shared => k.shared().state().state(c),
                KnowledgeMode::Full => k.view(0).state(c),
                KnowledgeMode::Local => {
                    let mut s = CellState::Unknown;
                    for i in 0..k.agents() {
                        match k.memory(i).state(c) {
                            CellState::Unknown => {}
                            other => {
                                s = other;
                                if s == CellState::Blocked {
                                    break;
                                }
                            }
                        }
                    }
                    s
                }
            }
        };
        if k.config().mode == KnowledgeMode::Full && k.agents() == 0 {
            return hash_rows(self.world.grid());
        }
        (0..dims.height)
            .map(|r| {
                (0..dims.width)
                    .map(|c| known_char(state(r * dims.width + c)))
                    .collect()
            })
            .collect()
    }

    /// The known map (and, simulated, the true one).
    pub fn snapshot(&self) -> api::MapSnapshot {
        let dims = self.world.dims();
        api::MapSnapshot {
            version: self.map_version(),
            width: dims.width,
            height: dims.height,
            known: self.known_rows(),
            truth: match &self.world {
                World::Simulated(e) => Some(hash_rows(e.grid())),
                World::External(_) => None,
            },
        }
    }

    /// The shared map's changes after `since`; `None` when the log no longer holds them all
    /// (it keeps the last `knowledge::LOG_TAIL`): the caller takes the whole map instead.
    pub fn deltas_since(&self, since: u64) -> Result<Option<api::MapDeltas>> {
        let shared = self.hybrid.fleet().knowledge.shared();
        let version = shared.version();
        if since > version {
            return Err(SessionError::field(
                "since",
                format!("version {since} is newer than the map's version {version}"),
            ));
        }
        let dims = self.world.dims();
        Ok(shared.deltas_since(since).map(|deltas| api::MapDeltas {
            since,
            version,
            deltas: deltas.iter().map(|d| update_of(dims, d)).collect(),
        }))
    }

    /// About the bytes the session's growing parts hold: every agent's knowledge, the shared
    /// map's log, pending changes and the step results held for reconnecting clients.
    pub fn held_bytes(&self) -> usize {
        self.hybrid.fleet().knowledge.bytes() + self.recent_bytes
    }

    pub fn metrics(&self) -> api::SessionMetrics {
        let h = self.hybrid.hybrid_stats();
        let t = self.hybrid.fleet().knowledge.traffic();
        let steps = self.world.step_count();
        api::SessionMetrics {
            steps,
            arrivals: self.counters.arrivals,
            dstar_steps: h.dstar,
            crowded_steps: h.crowded,
            loop_steps: h.looped,
            no_path_steps: h.no_path,
            stall_steps: self.hybrid.stall_stats().agent_steps,
            shield_interventions: h.shield_interventions,
            policy_inferences: h.policy_inferences,
            deltas_sent: t.cells_sent,
            delta_bytes: t.bytes_sent,
            full_sync_bytes: t.full_sync_bytes,
            map_version: self.map_version(),
            step_ms_mean: if h.steps == 0 {
                0.0
            } else {
                self.counters.step_ms_sum / h.steps as f64
            },
            step_ms_max: self.counters.step_ms_max,
            budget: self
                .config
                .step_budget_ms
                .map(|_| self.hybrid.fallback_sums().into()),
            episode: match &self.world {
                World::Simulated(e) => serde_json::to_value(e.metrics()).ok(),
                World::External(_) => None,
            },
        }
    }
}
