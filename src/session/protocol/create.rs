//! A new session from its request. This file exists because creation is the longest
//! check of all (the map, the settings, every agent, the limits) and the one place that
//! assembles a world, a hybrid controller and a session; each of those is a named step
//! below, run in the order of [`Session::create_as`].

use super::convert::sim_config;
use super::error::{Result, SessionError};
use super::session::{Counters, Session, DEFAULT_INTERVAL_MS};
use super::turning::first_headings;
use super::validate::{build_map, check_agent, check_config, check_name, check_sides};
use super::world::{External, World};
use crate::fleet::PolicySetup;
use crate::grid::{Cell, Grid};
use crate::hybrid::{Hybrid, HybridConfig};
use crate::knowledge::{self, Delta, ShareConfig};
use crate::learned::PolicyNet;
use crate::maps::{self, place_agents};
use crate::sim::{CollisionSystem, Env, FleetObs};
use chs_api as api;
use chs_api::limits::Limits;
use std::collections::{HashMap, VecDeque};
use std::sync::Arc;
use tokio::sync::broadcast;
use uuid::Uuid;

/// One agent of a new session: its id, start and goal.
struct Spec {
    id: String,
    start: Cell,
    goal: Cell,
}

/// The agents of a new session, named and drawn, in slot order.
struct Fleet {
    specs: Vec<Spec>,
    /// The slot of each id.
    index: HashMap<String, usize>,
}

fn now_secs() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0)
}

impl Session {
    /// A new session. `owner` is the creating token (kept for authorization). Its map has
    /// at most 4096 rows and columns (a stored session is recovered with
    /// [`Session::create_as`], whatever its size).
    pub fn create(
        req: api::CreateSession,
        model: Arc<dyn PolicyNet>,
        limits: &Limits,
        owner: Option<String>,
    ) -> Result<Session> {
        check_sides(&req.map)?;
        Session::create_as(req, model, limits, owner, Uuid::new_v4(), now_secs())
    }

    /// [`Session::create`] with a given id and creation time (recovery).
    pub fn create_as(
        req: api::CreateSession,
        model: Arc<dyn PolicyNet>,
        limits: &Limits,
        owner: Option<String>,
        id: Uuid,
        created_at: u64,
    ) -> Result<Session> {
        check_name(req.name.as_deref())?;
        check_config(&req.config, req.world)?;
        let grid = build_map(&req.map, limits)?;
        let total = fleet_size(&req, &grid, limits)?;
        let fleet = fleet_of(&req, &grid, total)?;
        let world = match req.world {
            api::World::Simulated => simulated_world(&req, &grid, &fleet)?,
            api::World::External => external_world(&req.config, &grid, &fleet)?,
        };
        let hybrid = hybrid_for(&req, &grid, fleet.specs.len(), model)?;
        let (events, _) = broadcast::channel(event_buffer(limits, fleet.specs.len()));
        let cfg = &req.config;
        let n = fleet.specs.len();
        let mut headings = first_headings(cfg.motion, &req.agents)?;
        if cfg.motion == api::Motion::Rotate {
            // The drawn agents face north.
            headings.resize(n, crate::motion::Heading::North);
        }
        Ok(Session {
            id,
            owner,
            name: req.name.clone(),
            created_at,
            interval_ms: cfg.step_interval_ms.unwrap_or(DEFAULT_INTERVAL_MS),
            config: cfg.clone(),
            running: world.is_simulated() && cfg.step_interval_ms.is_some(),
            world,
            hybrid,
            ids: fleet.specs.into_iter().map(|s| s.id).collect(),
            index: fleet.index,
            last: None,
            recent: VecDeque::new(),
            recent_bytes: 0,
            decisions: vec![None; n],
            events,
            counters: Counters::default(),
            max_agents: limits.max_agents as usize,
            max_agent_cells: limits.max_agent_cells,
            obs: FleetObs::default(),
            actions: Vec::new(),
            headings,
            commands: Vec::new(),
            held: Default::default(),
            logged: 0,
        })
    }
}

/// How many agents the request asks for (named and drawn), within the server's limits.
fn fleet_size(req: &api::CreateSession, grid: &Grid, limits: &Limits) -> Result<u64> {
    let random = req
        .random_agents
        .as_ref()
        .map(|r| r.count as u64)
        .unwrap_or(0);
    let total = req.agents.len() as u64 + random;
    if total > limits.max_agents {
        return Err(SessionError::limit(
            "agents",
            format!(
                "{total} agents asked for; this server allows at most {} per session",
                limits.max_agents
            ),
        ));
    }
    let cells = grid.len() as u64;
    if total.max(1) * cells > limits.max_agent_cells {
        return Err(SessionError::limit(
            "agents",
            format!(
                "{total} agents on {cells} cells is {} agent-cells; this server allows at \
                 most {} per session (each agent keeps its own memory of the map)",
                total.max(1) * cells,
                limits.max_agent_cells
            ),
        ));
    }
    Ok(total)
}

/// The named agents, checked one by one, then the drawn ones (ids `a0`, `a1`, ... that
/// are not taken, on free starts) until there are `total`.
fn fleet_of(req: &api::CreateSession, grid: &Grid, total: u64) -> Result<Fleet> {
    let mut index = HashMap::new();
    let mut taken = HashMap::new();
    let mut specs = Vec::new();
    for (k, a) in req.agents.iter().enumerate() {
        check_agent(grid, a, &format!("agents[{k}]"), &index, &taken)?;
        index.insert(a.id.clone(), k);
        taken.insert(Cell::from(a.start), a.id.clone());
        specs.push(Spec {
            id: a.id.clone(),
            start: a.start.into(),
            goal: a.goal.into(),
        });
    }
    let Some(r) = req.random_agents.as_ref().filter(|r| r.count > 0) else {
        return Ok(Fleet { specs, index });
    };
    let (starts, goals) = place_agents(grid, r.count as usize + specs.len(), r.seed)
        .map_err(|e| SessionError::field("random_agents.count", e))?;
    let mut k = 0;
    for (start, goal) in starts.into_iter().zip(goals) {
        if specs.len() as u64 >= total {
            break;
        }
        if taken.contains_key(&start) {
            continue;
        }
        let mut id = format!("a{k}");
        while index.contains_key(&id) {
            k += 1;
            id = format!("a{k}");
        }
        k += 1;
        index.insert(id.clone(), specs.len());
        taken.insert(start, id.clone());
        specs.push(Spec { id, start, goal });
    }
    if (specs.len() as u64) < total {
        return Err(SessionError::field(
            "random_agents.count",
            "not enough free cells for the agents asked for",
        ));
    }
    Ok(Fleet { specs, index })
}

/// The engine's simulator on `grid`, once every goal is reachable (goals may be shared).
fn simulated_world(req: &api::CreateSession, grid: &Grid, fleet: &Fleet) -> Result<World> {
    let inst = maps::Instance {
        grid: grid.clone(),
        starts: fleet.specs.iter().map(|s| s.start).collect(),
        goals: fleet.specs.iter().map(|s| s.goal).collect(),
    };
    // Reachability, named by agent id.
    if let Some((k, detail)) = inst.problem() {
        let agent = k.and_then(|k| fleet.specs.get(k)).map(|s| s.id.clone());
        let field = match k {
            Some(k) if k < req.agents.len() => format!("agents[{k}]"),
            Some(_) => "random_agents".into(),
            None => "agents".into(),
        };
        let detail = match &agent {
            Some(id) => format!("agent {id:?}: {detail}"),
            None => detail,
        };
        return Err(SessionError::Invalid {
            field: Some(field),
            agent,
            detail,
        });
    }
    let env = Env::new(&inst, sim_config(&req.config, grid))
        .map_err(|e| SessionError::field("agents", e))?;
    Ok(World::Simulated(Box::new(env)))
}

/// Robots reported by an outside controller, standing at their starts. Goals may be
/// shared, in every `on_target` mode (a station's queue: `docs/shared-goals.md`), as in
/// step reports.
fn external_world(cfg: &api::SessionConfig, grid: &Grid, fleet: &Fleet) -> Result<World> {
    let side = 2 * cfg.obs_radius as usize + 1;
    let mut x = External {
        grid: grid.clone(),
        radius: cfg.obs_radius,
        positions: Vec::new(),
        goals: Vec::new(),
        active: Vec::new(),
        removed: Vec::new(),
        arrived: Vec::new(),
        finish: cfg.on_target == api::OnTarget::Finish,
        step: 0,
        windows: Vec::with_capacity(fleet.specs.len() * side * side),
        occ: Vec::new(),
        held: Vec::new(),
    };
    for s in &fleet.specs {
        x.add(s.start, s.goal);
    }
    x.settle();
    Ok(World::External(Box::new(x)))
}

/// The execution the joint actions are planned for: a simulated world's collision system,
/// an external controller's `execution` (real robots by default).
pub(super) fn planned_for(cfg: &api::SessionConfig, simulated: bool) -> CollisionSystem {
    if simulated {
        cfg.collision.into()
    } else {
        match cfg.execution.unwrap_or_default() {
            api::Execution::Simultaneous => CollisionSystem::Simultaneous,
            api::Execution::Sequential => CollisionSystem::Priority,
        }
    }
}

/// The hybrid controller of `n` agents on `grid`. An external world's floor plan is what
/// everyone knows up front.
fn hybrid_for(
    req: &api::CreateSession,
    grid: &Grid,
    n: usize,
    model: Arc<dyn PolicyNet>,
) -> Result<Hybrid> {
    let cfg = &req.config;
    let simulated = req.world == api::World::Simulated;
    let mode = knowledge::KnowledgeMode::from(cfg.knowledge);
    let setup = PolicySetup {
        dims: grid.dims(),
        collision: planned_for(cfg, simulated),
        on_target: cfg.on_target.into(),
        agents: n,
        share: ShareConfig {
            mode,
            period: cfg.share_period,
            range: cfg.share_range,
        },
        known: Some(grid),
        seed: cfg.seed,
    };
    // Under `sequential` the plan is carried out in agent order inside the inheritance,
    // so a controller that executes one robot at a time does exactly what it is told.
    let hcfg = HybridConfig::from(cfg);
    let mut hybrid = crate::catalog::hybrid(&setup, model, hcfg)
        .map_err(|e| SessionError::field("config", e))?;
    if !simulated && mode != knowledge::KnowledgeMode::Full {
        let walls: Vec<Delta> = (0..grid.len() as u32)
            .filter(|&c| crate::grid::Passability::is_blocked(grid, c))
            .map(|cell| Delta {
                cell,
                blocked: true,
            })
            .collect();
        hybrid.report_cells(0, &walls);
    }
    Ok(hybrid)
}

/// About what a session's broadcast channel may hold, in bytes: a viewer that lags keeps
/// the events it has not read alive, and for a large fleet `ws_buffer` step results are
/// hundreds of megabytes.
pub const EVENT_BUFFER_BYTES: usize = 64 << 20;

/// The events a session buffers for its slowest viewer: `ws_buffer`, fewer where that many
/// step results of `agents` robots would hold more than [`EVENT_BUFFER_BYTES`] (estimated
/// as an event estimates itself, with paths of 16 cells), and never fewer than 4.
fn event_buffer(limits: &Limits, agents: usize) -> usize {
    let per_event = 256 * agents.max(1) + 16 * 16 * agents;
    let fits = (EVENT_BUFFER_BYTES / per_event).max(4);
    (limits.ws_buffer.max(1) as usize).min(fits)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Small fleets buffer `ws_buffer` events; large ones fewer, within about
    /// [`EVENT_BUFFER_BYTES`] of step results, and never fewer than 4.
    #[test]
    fn a_sessions_event_buffer_is_bounded_in_bytes() {
        let limits = Limits::default();
        assert_eq!(event_buffer(&limits, 8), 256);
        let big = event_buffer(&limits, 10_000);
        assert!((4..256).contains(&big), "{big}");
        assert!(big * 512 * 10_000 <= EVENT_BUFFER_BYTES);
        assert_eq!(event_buffer(&limits, 10_000_000), 4);
    }
}
