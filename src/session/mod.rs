//! Sessions: one shared map and one fleet of hybrid agents each, driven step by step by an
//! outside controller or by the engine's simulator.
//!
//! A [`Session`] speaks the wire protocol of `chs-api` (it is the protocol's
//! implementation) but knows nothing of HTTP: the HTTP layer finds the session, locks it,
//! calls one method and translates the [`SessionError`]. Every method validates its whole
//! input before it changes anything, so a refused request leaves the session as it was.
//!
//! Events (step results, map deltas, arrivals, mode switches) go out on a bounded
//! broadcast channel: a slow subscriber loses events (and is told how many), it never slows
//! the session down.

mod world;

pub mod registry;
pub mod store;

use crate::fleet::PolicySetup;
use crate::grid::{Action, Cell, Grid};
use crate::hybrid::{Decision, Hybrid, HybridConfig, Reason as HReason};
use crate::knowledge::{CellState, Delta, KnowledgeMode as KMode, ShareConfig, NOT_SENSED};
use crate::learned::brain::Sampling as PSampling;
use crate::learned::PolicyNet;
use crate::maps::{self, place_agents};
use crate::sim::{CollisionSystem, Env, FleetObs, OnTarget as SOnTarget, SimConfig};
use chs_api as api;
use chs_api::limits::Limits;
use std::collections::{HashMap, VecDeque};
use std::sync::Arc;
use tokio::sync::broadcast;
use uuid::Uuid;
pub use world::{apply_response, reports_of, External, World};

/// The longest planned path reported per agent.
pub const PATH_CELLS: usize = 32;
/// Step results kept for WebSocket clients that reconnect (`subscribe` with `since_seq`).
pub const REPLAY_STEPS: usize = 64;
/// The default clock interval of a simulated world.
pub const DEFAULT_INTERVAL_MS: u64 = 200;

/// Why a session refused a request. The HTTP layer maps each kind to a status.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum SessionError {
    /// The request contradicts itself or the session (422).
    #[error("{detail}")]
    Invalid {
        field: Option<String>,
        agent: Option<String>,
        detail: String,
    },
    /// Beyond a configured limit of the map or fleet (422, `urn:chs:limit`).
    #[error("{detail}")]
    Limit { field: String, detail: String },
    /// An out-of-order or reused `seq`, or an operation the session's state forbids (409).
    #[error("{detail}")]
    Conflict { detail: String },
    /// An agent of the session that does not exist (404).
    #[error("{detail}")]
    NotFound { detail: String },
    /// The engine failed (500); the detail is logged, never sent.
    #[error("{0}")]
    Internal(String),
    /// The change was applied but could not be stored, so it is not acknowledged (503);
    /// the session refuses further changes until a restart recovers it from the store.
    #[error("{0}")]
    Unavailable(String),
}

impl SessionError {
    pub(crate) fn field(field: impl Into<String>, detail: impl Into<String>) -> Self {
        SessionError::Invalid {
            field: Some(field.into()),
            agent: None,
            detail: detail.into(),
        }
    }
    fn agent(field: impl Into<String>, agent: &str, detail: impl Into<String>) -> Self {
        SessionError::Invalid {
            field: Some(field.into()),
            agent: Some(agent.to_string()),
            detail: detail.into(),
        }
    }
}

type Result<T> = std::result::Result<T, SessionError>;

/// The last accepted step, kept to answer a retry with the same response.
struct LastStep {
    seq: u64,
    request: api::StepRequest,
    response: Arc<api::StepResponse>,
}

/// Running counters behind `GET .../metrics`.
#[derive(Default, Clone, Copy, serde::Serialize, serde::Deserialize)]
struct Counters {
    arrivals: u64,
    step_ms_sum: f64,
    step_ms_max: f64,
}

/// A session's durable state (see [`Session::snapshot`]).
#[derive(serde::Serialize, serde::Deserialize)]
pub struct SessionSnapshot {
    world: WorldState,
    hybrid: crate::hybrid::HybridState,
    ids: Vec<String>,
    last: Option<(u64, api::StepRequest, api::StepResponse)>,
    decisions: Vec<Option<Decision>>,
    counters: Counters,
    running: bool,
    interval_ms: u64,
}

#[derive(serde::Serialize, serde::Deserialize)]
enum WorldState {
    Simulated(Box<crate::sim::EnvState>),
    External(Box<External>),
}

/// One session: its world, its hybrid controller and everything it has promised.
pub struct Session {
    pub id: Uuid,
    /// The key of the token that created it (authentication); `None` when auth is off.
    pub owner: Option<String>,
    name: Option<String>,
    pub created_at: u64,
    config: api::SessionConfig,
    world: World,
    hybrid: Hybrid,
    /// Agent id per slot (slots are never reused; removed agents keep theirs).
    ids: Vec<String>,
    index: HashMap<String, usize>,
    last: Option<LastStep>,
    /// `(previous seq, seq, step_result)` of the last steps.
    recent: VecDeque<(u64, u64, Arc<api::ServerMessage>)>,
    decisions: Vec<Option<Decision>>,
    events: broadcast::Sender<Arc<api::ServerMessage>>,
    running: bool,
    interval_ms: u64,
    counters: Counters,
    max_agents: usize,
    max_agent_cells: u64,
    obs: FleetObs,
    actions: Vec<Action>,
    /// Log entries stored for this session, and how many the last snapshot covers.
    pub logged: u64,
    pub snapshot_at: u64,
}

fn to_cell(p: api::Pos) -> Cell {
    Cell::new(p.row, p.col)
}
fn to_pos(c: Cell) -> api::Pos {
    api::Pos::new(c.row, c.col)
}

fn valid_id(id: &str) -> bool {
    (1..=64).contains(&id.len())
        && id
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b"-_.:".contains(&b))
}

/// Builds the map a request names, within `limits`.
pub fn build_map(src: &api::MapSource, limits: &Limits) -> Result<Grid> {
    let check_dims = |h: u64, w: u64, field: &str| {
        if h == 0 || w == 0 {
            return Err(SessionError::field(
                field,
                "the map must have at least one cell",
            ));
        }
        if h * w > limits.max_cells {
            return Err(SessionError::Limit {
                field: field.into(),
                detail: format!(
                    "a {h} x {w} map has {} cells; this server allows at most {}",
                    h * w,
                    limits.max_cells
                ),
            });
        }
        Ok(())
    };
    let grid = match src {
        api::MapSource::Rows { rows } => {
            let w = rows.first().map(|r| r.chars().count()).unwrap_or(0) as u64;
            check_dims(rows.len() as u64, w, "map.rows")?;
            let mut bools = Vec::with_capacity(rows.len());
            for (r, row) in rows.iter().enumerate() {
                if row.chars().count() as u64 != w {
                    return Err(SessionError::field(
                        format!("map.rows[{r}]"),
                        format!("row {r} has {} cells, row 0 has {w}", row.chars().count()),
                    ));
                }
                let mut out = Vec::with_capacity(w as usize);
                for (c, ch) in row.chars().enumerate() {
                    out.push(match ch {
                        '.' | 'G' | 'S' => false,
                        '#' | '@' | 'T' | 'O' => true,
                        _ => {
                            return Err(SessionError::field(
                                format!("map.rows[{r}]"),
                                format!(
                                    "row {r}, column {c}: {ch:?} is not a map cell \
                                     (use '.' for free, '#' for blocked)"
                                ),
                            ))
                        }
                    });
                }
                bools.push(out);
            }
            Grid::from_bool_rows(&bools).map_err(|e| SessionError::field("map.rows", e))?
        }
        api::MapSource::Movingai { text } => {
            if text.len() as u64 > limits.max_cells * 2 + 1024 {
                return Err(SessionError::Limit {
                    field: "map.text".into(),
                    detail: format!("the map text is larger than {} cells", limits.max_cells),
                });
            }
            let g = maps::parse_map(text)
                .map_err(|e| SessionError::field("map.text", format!("MovingAI map: {e}")))?;
            check_dims(g.dims().height as u64, g.dims().width as u64, "map.text")?;
            g
        }
        api::MapSource::Generate(g) => {
            check_dims(g.height as u64, g.width as u64, "map")?;
            if !(0.0..=0.9).contains(&g.density) {
                return Err(SessionError::field(
                    "map.density",
                    format!("density must be in [0, 0.9], got {}", g.density),
                ));
            }
            let built = match g.generator {
                api::Generator::Random => maps::random_grid(g.height, g.width, g.density, g.seed),
                api::Generator::Maze => maps::maze(g.height, g.width, 2, 1, g.seed),
                api::Generator::Warehouse => maps::warehouse_fitting(g.height, g.width),
            };
            built.map_err(|e| SessionError::field("map", e))?
        }
    };
    Ok(grid)
}

fn check_config(c: &api::SessionConfig, world: api::World) -> Result<()> {
    let range = |field: &str, v: u64, lo: u64, hi: u64| {
        if (lo..=hi).contains(&v) {
            Ok(())
        } else {
            Err(SessionError::field(
                format!("config.{field}"),
                format!("{field} must be in {lo}..={hi}, got {v}"),
            ))
        }
    };
    range("obs_radius", c.obs_radius as u64, 1, 10)?;
    range("crowd_range", c.crowd_range as u64, 1, 10)?;
    range("share_period", c.share_period as u64, 1, 10_000)?;
    if let Some(r) = c.share_range {
        range("share_range", r as u64, 1, 100_000)?;
    }
    if let Some(ms) = c.step_interval_ms {
        range("step_interval_ms", ms, 10, 60_000)?;
        if world == api::World::External {
            return Err(SessionError::field(
                "config.step_interval_ms",
                "only simulated worlds step by themselves",
            ));
        }
    }
    if world == api::World::External && c.on_target == api::OnTarget::Restart {
        return Err(SessionError::field(
            "config.on_target",
            "restart draws goals in a simulated world; give external agents new goals with \
             PUT /v1/sessions/{id}/agents/{agent}/goal",
        ));
    }
    Ok(())
}

/// Refuses a cell outside the map or blocked on it, naming the agent and the field.
fn free_cell(grid: &Grid, p: api::Pos, what: &str, field: &str, agent: &str) -> Result<()> {
    let c = to_cell(p);
    if !grid.contains(c) {
        let d = grid.dims();
        return Err(SessionError::agent(
            field,
            agent,
            format!(
                "{what} (row {}, col {}) is outside the {} x {} map",
                p.row, p.col, d.height, d.width
            ),
        ));
    }
    if grid.blocked_at(c) {
        return Err(SessionError::agent(
            field,
            agent,
            format!("{what} (row {}, col {}) is a blocked cell", p.row, p.col),
        ));
    }
    Ok(())
}

/// Checks a new agent against the map and the fleet (`taken`: cells of active agents).
fn check_agent(
    grid: &Grid,
    spec: &api::AgentSpec,
    field: &str,
    index: &HashMap<String, usize>,
    taken: &HashMap<Cell, String>,
) -> Result<()> {
    if !valid_id(&spec.id) {
        return Err(SessionError::field(
            format!("{field}.id"),
            format!(
                "agent id {:?} must be 1 to 64 letters, digits, '-', '_', '.' or ':'",
                spec.id
            ),
        ));
    }
    if index.contains_key(&spec.id) {
        return Err(SessionError::agent(
            format!("{field}.id"),
            &spec.id,
            format!("agent id {:?} is already in the session", spec.id),
        ));
    }
    for (what, p) in [("start", spec.start), ("goal", spec.goal)] {
        free_cell(grid, p, what, &format!("{field}.{what}"), &spec.id)?;
    }
    if let Some(other) = taken.get(&to_cell(spec.start)) {
        return Err(SessionError::agent(
            format!("{field}.start"),
            &spec.id,
            format!(
                "start (row {}, col {}) is where agent {other:?} stands",
                spec.start.row, spec.start.col
            ),
        ));
    }
    Ok(())
}

/// A map's rows in the wire's alphabet (`.` free, `#` blocked).
fn hash_rows(grid: &Grid) -> Vec<String> {
    grid.to_ascii_rows()
        .iter()
        .map(|r| r.replace('@', "#"))
        .collect()
}

fn now_secs() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0)
}

fn mode_of(r: HReason) -> (api::Mode, api::Reason) {
    match r {
        HReason::Dstar => (api::Mode::Dstar, api::Reason::Dstar),
        HReason::Crowded => (api::Mode::Policy, api::Reason::Crowded),
        HReason::Loop => (api::Mode::Policy, api::Reason::Loop),
        HReason::NoPath => (api::Mode::Policy, api::Reason::NoPath),
    }
}

/// Parses one reported window into `out` (one byte a cell).
fn parse_window(rows: &[String], side: usize, field: &str, id: &str, out: &mut [u8]) -> Result<()> {
    if rows.len() != side {
        return Err(SessionError::agent(
            field,
            id,
            format!(
                "the window has {} rows; with obs_radius {} it must have {side}",
                rows.len(),
                (side - 1) / 2
            ),
        ));
    }
    for (r, row) in rows.iter().enumerate() {
        if row.chars().count() != side {
            return Err(SessionError::agent(
                format!("{field}[{r}]"),
                id,
                format!(
                    "window row {r} has {} cells; it must have {side}",
                    row.chars().count()
                ),
            ));
        }
        for (c, ch) in row.chars().enumerate() {
            out[r * side + c] = match ch {
                '.' => 0,
                '#' | '@' | 'T' => 1,
                '?' => NOT_SENSED,
                _ => {
                    return Err(SessionError::agent(
                        format!("{field}[{r}]"),
                        id,
                        format!("window row {r}, column {c}: {ch:?} is not '.', '#' or '?'"),
                    ))
                }
            };
        }
    }
    Ok(())
}

impl Session {
    /// A new session. `owner` is the creating token (kept for authorization).
    pub fn create(
        req: api::CreateSession,
        model: Arc<dyn PolicyNet>,
        limits: &Limits,
        owner: Option<String>,
    ) -> Result<Session> {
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
        if let Some(n) = &req.name {
            if n.chars().count() > 100 {
                return Err(SessionError::field(
                    "name",
                    "the name is longer than 100 characters",
                ));
            }
        }
        check_config(&req.config, req.world)?;
        let grid = build_map(&req.map, limits)?;
        let cfg = &req.config;
        let random = req
            .random_agents
            .as_ref()
            .map(|r| r.count as u64)
            .unwrap_or(0);
        let total = req.agents.len() as u64 + random;
        if total > limits.max_agents {
            return Err(SessionError::Limit {
                field: "agents".into(),
                detail: format!(
                    "{total} agents asked for; this server allows at most {} per session",
                    limits.max_agents
                ),
            });
        }
        let cells = grid.len() as u64;
        if total.max(1) * cells > limits.max_agent_cells {
            return Err(SessionError::Limit {
                field: "agents".into(),
                detail: format!(
                    "{total} agents on {cells} cells is {} agent-cells; this server allows at \
                     most {} per session (each agent keeps its own view of the map)",
                    total.max(1) * cells,
                    limits.max_agent_cells
                ),
            });
        }
        let mut index = HashMap::new();
        let mut taken = HashMap::new();
        let mut specs = Vec::new();
        for (k, a) in req.agents.iter().enumerate() {
            check_agent(&grid, a, &format!("agents[{k}]"), &index, &taken)?;
            index.insert(a.id.clone(), k);
            taken.insert(to_cell(a.start), a.id.clone());
            specs.push((a.id.clone(), to_cell(a.start), to_cell(a.goal)));
        }
        if let Some(r) = &req.random_agents {
            if r.count > 0 {
                let (starts, goals) = place_agents(&grid, r.count as usize + specs.len(), r.seed)
                    .map_err(|e| SessionError::field("random_agents.count", e))?;
                let mut k = 0;
                for (s, g) in starts.into_iter().zip(goals) {
                    if specs.len() as u64 >= total {
                        break;
                    }
                    if taken.contains_key(&s) {
                        continue;
                    }
                    let mut id = format!("a{k}");
                    while index.contains_key(&id) {
                        k += 1;
                        id = format!("a{k}");
                    }
                    k += 1;
                    index.insert(id.clone(), specs.len());
                    taken.insert(s, id.clone());
                    specs.push((id, s, g));
                }
                if (specs.len() as u64) < total {
                    return Err(SessionError::field(
                        "random_agents.count",
                        "not enough free cells for the agents asked for",
                    ));
                }
            }
        }
        let n = specs.len();
        let starts: Vec<Cell> = specs.iter().map(|s| s.1).collect();
        let goals: Vec<Cell> = specs.iter().map(|s| s.2).collect();
        let on_target = match cfg.on_target {
            api::OnTarget::Finish => SOnTarget::Finish,
            api::OnTarget::Nothing => SOnTarget::Nothing,
            api::OnTarget::Restart => SOnTarget::Restart,
        };
        let simulated = req.world == api::World::Simulated;
        let world = if simulated {
            let inst = maps::Instance {
                grid: grid.clone(),
                starts: starts.clone(),
                goals: goals.clone(),
            };
            // Reachability and distinct goals, named by agent id.
            if let Some((k, detail)) = inst.problem() {
                let agent = k.and_then(|k| specs.get(k)).map(|s| s.0.clone());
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
            let max_steps = match cfg.max_steps {
                None => crate::sim::default_max_steps(grid.dims().width.max(grid.dims().height)),
                Some(0) => u32::MAX,
                Some(m) => m,
            };
            let sim = SimConfig {
                obs_radius: cfg.obs_radius,
                on_target,
                collision: match cfg.collision {
                    api::Collision::Priority => CollisionSystem::Priority,
                    api::Collision::BlockBoth => CollisionSystem::BlockBoth,
                    api::Collision::Soft => CollisionSystem::Soft,
                },
                max_steps,
                seed: cfg.seed,
            };
            World::Simulated(Box::new(
                Env::new(&inst, sim).map_err(|e| SessionError::field("agents", e))?,
            ))
        } else {
            if cfg.on_target == api::OnTarget::Nothing {
                let mut seen = HashMap::new();
                for (id, _, g) in &specs {
                    if let Some(other) = seen.insert(*g, id.clone()) {
                        return Err(SessionError::agent(
                            format!("agents[{}].goal", index[id]),
                            id,
                            format!(
                                "goal {g} is also agent {other:?}'s goal; with on_target \
                                     \"nothing\" goals must differ"
                            ),
                        ));
                    }
                }
            }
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
                windows: Vec::with_capacity(n * side * side),
                occ: Vec::new(),
            };
            for (_, s, g) in &specs {
                x.add(*s, *g);
            }
            x.settle();
            World::External(Box::new(x))
        };
        let known_mode = match cfg.knowledge {
            api::KnowledgeMode::Full => KMode::Full,
            api::KnowledgeMode::Shared => KMode::Shared,
            api::KnowledgeMode::Local => KMode::Local,
        };
        let hcfg = HybridConfig {
            crowd_range: cfg.crowd_range,
            crowd_threshold: cfg.crowd_threshold as usize,
            loop_detection: cfg.loop_detection,
            shield: cfg.shield,
            inherit: cfg.shield,
            sampling: match cfg.sampling {
                api::Sampling::Sample => PSampling::Sample,
                api::Sampling::Argmax => PSampling::Argmax,
            },
            ..HybridConfig::default()
        };
        let setup = PolicySetup {
            dims: grid.dims(),
            collision: match (simulated, cfg.collision) {
                (true, api::Collision::Soft) => CollisionSystem::Soft,
                _ => CollisionSystem::Priority,
            },
            on_target,
            agents: n,
            share: ShareConfig {
                mode: known_mode,
                period: cfg.share_period,
                range: cfg.share_range,
            },
            known: Some(&grid),
            seed: cfg.seed,
        };
        let mut hybrid =
            Hybrid::new(&setup, model, hcfg).map_err(|e| SessionError::field("config", e))?;
        if !simulated && known_mode != KMode::Full {
            // The given floor plan is what everyone knows up front.
            let walls: Vec<Delta> = (0..grid.len() as u32)
                .filter(|&c| crate::grid::Passability::is_blocked(&grid, c))
                .map(|cell| Delta {
                    cell,
                    blocked: true,
                })
                .collect();
            hybrid.report_cells(0, &walls);
        }
        let (events, _) = broadcast::channel(limits.ws_buffer.max(1) as usize);
        let running = simulated && cfg.step_interval_ms.is_some();
        Ok(Session {
            id,
            owner,
            name: req.name.clone(),
            created_at,
            interval_ms: cfg.step_interval_ms.unwrap_or(DEFAULT_INTERVAL_MS),
            config: req.config.clone(),
            world,
            hybrid,
            ids: specs.iter().map(|s| s.0.clone()).collect(),
            index,
            last: None,
            recent: VecDeque::new(),
            decisions: vec![None; n],
            events,
            running,
            counters: Counters::default(),
            max_agents: limits.max_agents as usize,
            max_agent_cells: limits.max_agent_cells,
            obs: FleetObs::default(),
            actions: Vec::new(),
            logged: 0,
            snapshot_at: 0,
        })
    }

    /// The session's durable state: world, knowledge, agents, the last acknowledged step,
    /// counters and clock. Plans, the policy's recurrent state and the replay buffer of
    /// WebSocket clients are not part of it.
    pub fn snapshot_state(&self) -> SessionSnapshot {
        SessionSnapshot {
            world: match &self.world {
                World::Simulated(e) => WorldState::Simulated(Box::new(e.state())),
                World::External(x) => WorldState::External(x.clone()),
            },
            hybrid: self.hybrid.state(),
            ids: self.ids.clone(),
            last: self
                .last
                .as_ref()
                .map(|l| (l.seq, l.request.clone(), (*l.response).clone())),
            decisions: self.decisions.clone(),
            counters: self.counters,
            running: self.running,
            interval_ms: self.interval_ms,
        }
    }

    /// Puts back a [`Session::snapshot_state`] into a session created from the same
    /// request.
    pub fn restore(&mut self, snap: SessionSnapshot) -> Result<()> {
        let n = snap.ids.len();
        self.world = match snap.world {
            WorldState::Simulated(st) => World::Simulated(Box::new(
                Env::from_state(*st).map_err(SessionError::Internal)?,
            )),
            WorldState::External(x) => World::External(x),
        };
        if self.world.agents() != n || snap.decisions.len() != n {
            return Err(SessionError::Internal(
                "the snapshot's agents do not match its world".into(),
            ));
        }
        self.hybrid.restore(snap.hybrid);
        self.index = (0..n)
            .filter(|&i| !self.world.is_removed(i))
            .map(|i| (snap.ids[i].clone(), i))
            .collect();
        self.ids = snap.ids;
        self.last = snap.last.map(|(seq, request, response)| LastStep {
            seq,
            request,
            response: Arc::new(response),
        });
        self.decisions = snap.decisions;
        self.counters = snap.counters;
        self.running = snap.running;
        self.interval_ms = snap.interval_ms;
        Ok(())
    }

    fn emit(&self, m: api::ServerMessage) {
        // No receivers is fine: nobody is watching.
        let _ = self.events.send(Arc::new(m));
    }

    pub fn is_simulated(&self) -> bool {
        self.world.is_simulated()
    }
    pub fn seq(&self) -> u64 {
        self.last.as_ref().map(|l| l.seq).unwrap_or(0)
    }
    pub fn running(&self) -> bool {
        self.running
    }
    pub fn interval_ms(&self) -> u64 {
        self.interval_ms
    }
    pub fn is_done(&self) -> bool {
        self.world.is_done()
    }

    fn live_agents(&self) -> usize {
        (0..self.ids.len())
            .filter(|&i| !self.world.is_removed(i))
            .count()
    }

    fn map_version(&self) -> u64 {
        self.hybrid.fleet().knowledge.shared().version()
    }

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
            position: to_pos(self.world.position(i)),
            goal: to_pos(self.world.goal(i)),
            active,
            arrived: self.world.has_arrived(i),
            mode: d.map(|d| mode_of(d.reason).0),
            reason: d.map(|d| mode_of(d.reason).1),
            path: if active && i < self.hybrid.fleet().knowledge.agents() {
                self.hybrid
                    .fleet()
                    .path(i, PATH_CELLS)
                    .into_iter()
                    .map(to_pos)
                    .collect()
            } else {
                Vec::new()
            },
        }
    }

    fn agent_states(&self) -> Vec<api::AgentState> {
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

    fn known_rows(&self) -> Vec<String> {
        let k = &self.hybrid.fleet().knowledge;
        let dims = self.world.dims();
        let state = |c: u32| -> CellState {
            match k.config().mode {
                KMode::Shared => k.shared().state().state(c),
                KMode::Full => k.view(0).state(c),
                KMode::Local => {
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
        if k.config().mode == KMode::Full && k.agents() == 0 {
            return hash_rows(self.world.grid());
        }
        (0..dims.height)
            .map(|r| {
                (0..dims.width)
                    .map(|c| match state(r * dims.width + c) {
                        CellState::Free => '.',
                        CellState::Blocked => '#',
                        CellState::Unknown => '?',
                    })
                    .collect()
            })
            .collect()
    }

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

    /// The shared map's changes after `since`.
    pub fn deltas_since(&self, since: u64) -> Result<api::MapDeltas> {
        let shared = self.hybrid.fleet().knowledge.shared();
        let version = shared.version();
        if since > version {
            return Err(SessionError::field(
                "since",
                format!("version {since} is newer than the map's version {version}"),
            ));
        }
        let dims = self.world.dims();
        Ok(api::MapDeltas {
            since,
            version,
            deltas: shared
                .deltas_since(since)
                .iter()
                .map(|d| {
                    let c = dims.cell(d.cell);
                    api::CellUpdate {
                        row: c.row,
                        col: c.col,
                        blocked: d.blocked,
                    }
                })
                .collect(),
        })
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
            episode: match &self.world {
                World::Simulated(e) => serde_json::to_value(e.metrics()).ok(),
                World::External(_) => None,
            },
        }
    }

    /// Policy inference time so far (milliseconds), for the server's metrics.
    pub fn inference_ms(&self) -> f64 {
        self.hybrid.brain_ms()
    }

    fn slot(&self, id: &str, field: &str) -> Result<usize> {
        self.index
            .get(id)
            .copied()
            .ok_or_else(|| SessionError::Invalid {
                field: Some(field.into()),
                agent: Some(id.into()),
                detail: format!("agent {id:?} is not in this session"),
            })
    }

    fn check_cells(&self, cells: &[api::CellUpdate], field: &str) -> Result<()> {
        let dims = self.world.dims();
        for (k, c) in cells.iter().enumerate() {
            if !dims.contains(Cell::new(c.row, c.col)) {
                return Err(SessionError::field(
                    format!("{field}[{k}]"),
                    format!(
                        "cell (row {}, col {}) is outside the {} x {} map",
                        c.row, c.col, dims.height, dims.width
                    ),
                ));
            }
        }
        Ok(())
    }

    /// Applies validated cell changes: to the true map (simulated) or to everyone's
    /// knowledge (external). Returns the changes that took effect.
    fn apply_cells(&mut self, cells: &[api::CellUpdate]) -> Result<()> {
        let step = self.world.step_count();
        let dims = self.world.dims();
        match &mut self.world {
            World::Simulated(env) => {
                for c in cells {
                    env.set_cell(Cell::new(c.row, c.col), c.blocked)
                        .map_err(SessionError::Internal)?;
                }
            }
            World::External(_) => {
                let deltas: Vec<Delta> = cells
                    .iter()
                    .map(|c| Delta {
                        cell: dims.idx(Cell::new(c.row, c.col)),
                        blocked: c.blocked,
                    })
                    .collect();
                self.hybrid.report_cells(step, &deltas);
            }
        }
        Ok(())
    }

    /// One controller step (see [`api::StepRequest`]).
    pub fn step(&mut self, req: api::StepRequest) -> Result<Arc<api::StepResponse>> {
        self.step_inner(req, None)
    }

    /// Replays a logged step: the same validation and world update, but the acknowledged
    /// actions instead of planning. Fails when the outcome differs from the logged response
    /// (a log that does not belong to this session).
    pub fn replay_step(
        &mut self,
        req: api::StepRequest,
        actions: &[u8],
        response: api::StepResponse,
    ) -> Result<Arc<api::StepResponse>> {
        let got = self.step_inner(req, Some((actions, &response)))?;
        if *got != response {
            return Err(SessionError::Internal(format!(
                "replaying seq {} gave another outcome than the logged one",
                response.seq
            )));
        }
        Ok(got)
    }

    /// The request of the last accepted step.
    pub fn last_request(&self) -> Option<&api::StepRequest> {
        self.last.as_ref().map(|l| &l.request)
    }

    /// The joint action of the last step, POGEMA indices (what the log records).
    pub fn last_actions(&self) -> Vec<u8> {
        self.actions.iter().map(|a| a.index()).collect()
    }

    fn step_inner(
        &mut self,
        req: api::StepRequest,
        recorded: Option<(&[u8], &api::StepResponse)>,
    ) -> Result<Arc<api::StepResponse>> {
        if let Some(last) = &self.last {
            if req.seq == last.seq {
                if req == last.request {
                    return Ok(last.response.clone());
                }
                return Err(SessionError::Conflict {
                    detail: format!(
                        "seq {} was already used for a different request; send seq {} or later",
                        req.seq,
                        req.seq + 1
                    ),
                });
            }
            if req.seq < last.seq {
                return Err(SessionError::Conflict {
                    detail: format!(
                        "seq {} is older than the last accepted seq {}; send seq {} or later",
                        req.seq,
                        last.seq,
                        last.seq + 1
                    ),
                });
            }
        }
        if req.seq == 0 {
            return Err(SessionError::field("seq", "seq starts at 1"));
        }
        self.check_cells(&req.cells, "cells")?;
        let mut arrived_now = Vec::new();
        match &self.world {
            World::Simulated(env) => {
                if !req.agents.is_empty() {
                    return Err(SessionError::field(
                        "agents",
                        "a simulated world observes itself: send no agent reports",
                    ));
                }
                if env.is_done() {
                    return Err(SessionError::Conflict {
                        detail: format!(
                            "the simulated episode is over (step {}); create a new session",
                            env.step_count()
                        ),
                    });
                }
            }
            World::External(x) => {
                // Validate every report before anything changes.
                let side = x.side();
                let mut next = x.positions.clone();
                let mut windows = x.windows.clone();
                windows.fill(NOT_SENSED);
                let mut seen = vec![false; next.len()];
                let dims = x.grid.dims();
                for (k, a) in req.agents.iter().enumerate() {
                    let field = format!("agents[{k}]");
                    let i = self.slot(&a.id, &format!("{field}.id"))?;
                    if seen[i] {
                        return Err(SessionError::agent(
                            format!("{field}.id"),
                            &a.id,
                            format!("agent {:?} is reported twice", a.id),
                        ));
                    }
                    seen[i] = true;
                    let p = to_cell(a.position);
                    if !dims.contains(p) {
                        return Err(SessionError::agent(
                            format!("{field}.position"),
                            &a.id,
                            format!(
                                "position (row {}, col {}) is outside the {} x {} map",
                                p.row, p.col, dims.height, dims.width
                            ),
                        ));
                    }
                    let last = x.positions[i];
                    if Action::between(last, p).is_none() {
                        return Err(SessionError::agent(
                            format!("{field}.position"),
                            &a.id,
                            format!(
                                "position (row {}, col {}) is neither the last position \
                                 (row {}, col {}) nor next to it",
                                p.row, p.col, last.row, last.col
                            ),
                        ));
                    }
                    if !x.active[i] && p != last {
                        return Err(SessionError::agent(
                            format!("{field}.position"),
                            &a.id,
                            format!(
                                "agent {:?} has finished; give it a new goal before it moves",
                                a.id
                            ),
                        ));
                    }
                    next[i] = p;
                    if let Some(rows) = &a.window {
                        parse_window(
                            rows,
                            side,
                            &format!("{field}.window"),
                            &a.id,
                            &mut windows[i * side * side..(i + 1) * side * side],
                        )?;
                    }
                }
                let mut at: HashMap<Cell, usize> = HashMap::new();
                for (i, &cell) in next.iter().enumerate() {
                    if !x.active[i] {
                        continue;
                    }
                    if let Some(j) = at.insert(cell, i) {
                        return Err(SessionError::agent(
                            "agents",
                            &self.ids[i],
                            format!(
                                "agents {:?} and {:?} are both at (row {}, col {})",
                                self.ids[j], self.ids[i], cell.row, cell.col
                            ),
                        ));
                    }
                }
                let x = match &mut self.world {
                    World::External(x) => x,
                    World::Simulated(_) => unreachable!("matched above"),
                };
                x.positions = next;
                x.windows = windows;
                arrived_now = x.settle();
            }
        }
        // Everything is valid: apply.
        let t0 = std::time::Instant::now();
        self.apply_cells(&req.cells)?;
        let version_before = self.map_version();
        match &mut self.world {
            World::Simulated(env) => env.observe(&mut self.obs),
            World::External(x) => x.observe(&mut self.obs),
        }
        let mut actions = std::mem::take(&mut self.actions);
        let decided: Vec<Decision> = match recorded {
            None => {
                self.hybrid
                    .step(&self.obs, &mut actions)
                    .map_err(|e| SessionError::Internal(e.to_string()))?;
                self.hybrid.decisions().to_vec()
            }
            Some((logged, response)) => {
                if logged.len() != self.obs.len() {
                    return Err(SessionError::Internal(format!(
                        "logged seq {} has {} actions for {} agents",
                        req.seq,
                        logged.len(),
                        self.obs.len()
                    )));
                }
                actions.clear();
                for &a in logged {
                    actions.push(Action::from_index(a).ok_or_else(|| {
                        SessionError::Internal(format!("logged action index {a}"))
                    })?);
                }
                let mut d: Vec<Decision> = actions
                    .iter()
                    .map(|&action| Decision {
                        action,
                        reason: HReason::Dstar,
                        shielded: false,
                    })
                    .collect();
                for a in &response.actions {
                    if let Some(&i) = self.index.get(&a.id) {
                        if let Some(x) = d.get_mut(i) {
                            x.reason = match a.reason {
                                api::Reason::Dstar => HReason::Dstar,
                                api::Reason::Crowded => HReason::Crowded,
                                api::Reason::Loop => HReason::Loop,
                                api::Reason::NoPath => HReason::NoPath,
                            };
                            x.shielded = a.shielded;
                        }
                    }
                }
                self.hybrid.replay(&self.obs, d.clone());
                d
            }
        };
        let step_before = self.world.step_count();
        let mut new_goals = Vec::new();
        match &mut self.world {
            World::Simulated(env) => {
                let out = env.step(&actions);
                arrived_now = out.arrived;
                new_goals = out.new_goals;
            }
            World::External(x) => x.step += 1,
        }
        for &i in &new_goals {
            self.hybrid.reset_agent(i);
        }
        let ms = t0.elapsed().as_secs_f64() * 1e3;
        self.counters.step_ms_sum += ms;
        self.counters.step_ms_max = self.counters.step_ms_max.max(ms);
        self.counters.arrivals += arrived_now.len() as u64;
        let dims = self.world.dims();
        let mut out_actions = Vec::new();
        let mut switches = Vec::new();
        for (i, &d) in decided.iter().enumerate().take(self.ids.len()) {
            if !self.obs.active[i] {
                continue;
            }
            let from = self.obs.positions[i];
            let next = dims
                .step(dims.idx(from), d.action)
                .map(|c| dims.cell(c))
                .unwrap_or(from);
            let (mode, reason) = mode_of(d.reason);
            if self.decisions[i].map(|p| p.reason) != Some(d.reason) {
                switches.push((i, mode, reason));
            }
            self.decisions[i] = Some(d);
            out_actions.push(api::AgentAction {
                id: self.ids[i].clone(),
                action: d.action.index(),
                action_name: d.action.name().to_string(),
                next: to_pos(next),
                mode,
                reason,
                shielded: d.shielded,
            });
        }
        self.actions = actions;
        let response = Arc::new(api::StepResponse {
            seq: req.seq,
            step: self.world.step_count(),
            map_version: self.map_version(),
            actions: out_actions,
            arrived: arrived_now.iter().map(|&i| self.ids[i].clone()).collect(),
            done: self.world.is_done(),
        });
        // Events: mode switches, map deltas, arrivals, then the result with every agent.
        for (i, mode, reason) in switches {
            self.emit(api::ServerMessage::ModeSwitch {
                agent: self.ids[i].clone(),
                step: step_before,
                mode,
                reason,
            });
        }
        if self.map_version() > version_before {
            if let Ok(d) = self.deltas_since(version_before) {
                self.emit(api::ServerMessage::MapDelta(d));
            }
        }
        for &i in &arrived_now {
            self.emit(api::ServerMessage::Arrival {
                agent: self.ids[i].clone(),
                step: self.world.step_count(),
            });
        }
        let result = Arc::new(api::ServerMessage::StepResult {
            result: (*response).clone(),
            agents: self.agent_states(),
        });
        self.recent.push_back((self.seq(), req.seq, result.clone()));
        while self.recent.len() > REPLAY_STEPS {
            self.recent.pop_front();
        }
        let _ = self.events.send(result);
        if self.running && self.world.is_done() {
            self.running = false;
            self.emit(api::ServerMessage::ClockChanged {
                running: false,
                interval_ms: self.interval_ms,
            });
        }
        self.last = Some(LastStep {
            seq: req.seq,
            request: req,
            response: response.clone(),
        });
        Ok(response)
    }

    /// Steps a simulated world with the next `seq` (the clock, the viewer's "step").
    pub fn tick(&mut self) -> Result<Arc<api::StepResponse>> {
        if !self.is_simulated() {
            return Err(SessionError::Conflict {
                detail: "only simulated worlds step by themselves".into(),
            });
        }
        let seq = self.seq() + 1;
        self.step(api::StepRequest {
            seq,
            agents: Vec::new(),
            cells: Vec::new(),
        })
    }

    /// Step results after `seq` still held (for reconnecting clients), oldest first, or
    /// `None` when some of them are gone (the client must take a snapshot instead).
    pub fn replay_since(&self, seq: u64) -> Option<Vec<Arc<api::ServerMessage>>> {
        match self.recent.iter().position(|(_, s, _)| *s > seq) {
            None => Some(Vec::new()),
            Some(k) if self.recent[k].0 <= seq => Some(
                self.recent
                    .iter()
                    .skip(k)
                    .map(|(_, _, m)| m.clone())
                    .collect(),
            ),
            Some(_) => None,
        }
    }

    /// The `step_result` event of step `seq`, when still held.
    pub fn result_for(&self, seq: u64) -> Option<Arc<api::ServerMessage>> {
        self.recent
            .iter()
            .find(|(_, s, _)| *s == seq)
            .map(|(_, _, m)| m.clone())
    }

    /// A subscription that misses nothing: the receiver, then either the held results
    /// after `since_seq` or a snapshot, taken under one lock.
    pub fn subscribe_from(
        &self,
        since_seq: Option<u64>,
    ) -> (
        broadcast::Receiver<Arc<api::ServerMessage>>,
        Vec<Arc<api::ServerMessage>>,
    ) {
        let rx = self.events.subscribe();
        let backlog = match since_seq.and_then(|s| self.replay_since(s)) {
            Some(held) => held,
            None => vec![Arc::new(self.snapshot_message())],
        };
        (rx, backlog)
    }

    /// The `snapshot` message: state and map.
    pub fn snapshot_message(&self) -> api::ServerMessage {
        api::ServerMessage::Snapshot {
            state: self.state(),
            map: self.snapshot(),
        }
    }

    /// Adds agents (all or none).
    pub fn add_agents(&mut self, req: api::AddAgents) -> Result<api::ChangeAck> {
        let cells = self.world.dims().len() as u64;
        let slots = (self.ids.len() + req.agents.len()) as u64;
        if slots * cells > self.max_agent_cells {
            return Err(SessionError::Limit {
                field: "agents".into(),
                detail: format!(
                    "{slots} agent slots on {cells} cells exceed this server's {} agent-cells \
                     per session",
                    self.max_agent_cells
                ),
            });
        }
        if self.live_agents() + req.agents.len() > self.max_agents {
            return Err(SessionError::Limit {
                field: "agents".into(),
                detail: format!(
                    "the session would have {} agents; this server allows at most {}",
                    self.live_agents() + req.agents.len(),
                    self.max_agents
                ),
            });
        }
        let grid = self.world.grid().clone();
        let mut index = self.index.clone();
        let mut taken: HashMap<Cell, String> = (0..self.ids.len())
            .filter(|&i| self.world.is_active(i))
            .map(|i| (self.world.position(i), self.ids[i].clone()))
            .collect();
        for (k, a) in req.agents.iter().enumerate() {
            check_agent(&grid, a, &format!("agents[{k}]"), &index, &taken)?;
            if self.is_simulated() {
                let labels = grid.components();
                if labels[grid.idx(to_cell(a.start)) as usize]
                    != labels[grid.idx(to_cell(a.goal)) as usize]
                {
                    return Err(SessionError::agent(
                        format!("agents[{k}].goal"),
                        &a.id,
                        "the goal cannot be reached from the start on this map",
                    ));
                }
            }
            index.insert(a.id.clone(), usize::MAX);
            taken.insert(to_cell(a.start), a.id.clone());
        }
        for a in req.agents {
            let i = match &mut self.world {
                World::Simulated(env) => env
                    .add_agent(to_cell(a.start), to_cell(a.goal))
                    .map_err(SessionError::Internal)?,
                World::External(x) => {
                    let i = x.add(to_cell(a.start), to_cell(a.goal));
                    x.settle();
                    i
                }
            };
            debug_assert_eq!(i, self.ids.len());
            self.index.insert(a.id.clone(), i);
            self.ids.push(a.id);
            self.decisions.push(None);
        }
        self.emit_fleet();
        Ok(self.ack())
    }

    fn ack(&self) -> api::ChangeAck {
        api::ChangeAck {
            map_version: self.map_version(),
            agents: self.live_agents() as u32,
        }
    }

    fn emit_fleet(&self) {
        self.emit(api::ServerMessage::FleetChanged {
            agents: self.agent_states(),
        });
    }

    /// The slot of a live agent named in a path (404 when there is none).
    fn live(&self, id: &str) -> Result<usize> {
        self.index
            .get(id)
            .copied()
            .ok_or_else(|| SessionError::NotFound {
                detail: format!("agent {id:?} is not in this session"),
            })
    }

    pub fn remove_agent(&mut self, id: &str) -> Result<api::ChangeAck> {
        let i = self.live(id)?;
        match &mut self.world {
            World::Simulated(env) => env.remove_agent(i),
            World::External(x) => {
                x.active[i] = false;
                x.removed[i] = true;
            }
        }
        self.index.remove(id);
        self.hybrid.reset_agent(i);
        self.decisions[i] = None;
        self.emit_fleet();
        Ok(self.ack())
    }

    pub fn set_goal(&mut self, id: &str, goal: api::Pos) -> Result<api::ChangeAck> {
        let i = self.live(id)?;
        let g = to_cell(goal);
        free_cell(self.world.grid(), goal, "goal", "goal", id)?;
        let knowledge = &self.hybrid.fleet().knowledge;
        // An agent added since the last step has no knowledge of its own yet: it will start
        // from the shared map, so that is what to check.
        let known = if i < knowledge.agents() {
            knowledge.view(i).state(self.world.dims().idx(g))
        } else {
            knowledge.shared().state().state(self.world.dims().idx(g))
        };
        if !self.is_simulated() && known == CellState::Blocked {
            return Err(SessionError::agent(
                "goal",
                id,
                format!("goal (row {}, col {}) is known to be blocked", g.row, g.col),
            ));
        }
        let arrived = match &mut self.world {
            World::Simulated(env) => {
                env.set_goal(i, g)
                    .map_err(|e| SessionError::Conflict { detail: e })?
                    .arrived
            }
            World::External(x) => {
                if !x.active[i] {
                    let p = x.positions[i];
                    if let Some(j) = (0..x.positions.len())
                        .find(|&j| j != i && x.active[j] && x.positions[j] == p)
                    {
                        return Err(SessionError::Conflict {
                            detail: format!(
                                "agent {id:?} finished at (row {}, col {}) and agent {:?} \
                                 stands there now",
                                p.row, p.col, self.ids[j]
                            ),
                        });
                    }
                }
                x.goals[i] = g;
                x.active[i] = true;
                x.arrived[i] = false;
                x.settle()
            }
        };
        self.counters.arrivals += arrived.len() as u64;
        self.hybrid.reset_agent(i);
        self.emit_fleet();
        Ok(self.ack())
    }

    /// Cells found changed outside a step.
    pub fn update_cells(&mut self, req: api::CellUpdates) -> Result<api::ChangeAck> {
        self.check_cells(&req.cells, "cells")?;
        let before = self.map_version();
        self.apply_cells(&req.cells)?;
        if self.map_version() > before {
            if let Ok(d) = self.deltas_since(before) {
                self.emit(api::ServerMessage::MapDelta(d));
            }
        }
        Ok(self.ack())
    }

    /// Runs or pauses a simulated world's clock.
    pub fn set_clock(&mut self, c: api::Clock) -> Result<api::Clock> {
        if !self.is_simulated() {
            return Err(SessionError::Conflict {
                detail: "an external world is stepped by its controller; it has no clock".into(),
            });
        }
        if let Some(ms) = c.interval_ms {
            if !(10..=60_000).contains(&ms) {
                return Err(SessionError::field(
                    "interval_ms",
                    format!("interval_ms must be in 10..=60000, got {ms}"),
                ));
            }
            self.interval_ms = ms;
        }
        if c.running && self.world.is_done() {
            return Err(SessionError::Conflict {
                detail: "the simulated episode is over".into(),
            });
        }
        self.running = c.running;
        self.emit(api::ServerMessage::ClockChanged {
            running: self.running,
            interval_ms: self.interval_ms,
        });
        Ok(api::Clock {
            running: self.running,
            interval_ms: Some(self.interval_ms),
        })
    }

    /// Tells subscribers the session is gone.
    pub fn close(&self) {
        self.emit(api::ServerMessage::SessionClosed);
    }
}
