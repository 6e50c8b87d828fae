//! # chs-api: the wire protocol of the CHS planning service
//!
//! Every JSON body the service accepts or returns over REST, and every message on its
//! WebSocket, is one of the types here. The server, its tests and any Rust client depend on
//! this crate, so the protocol is described once. `asyncapi.yaml` next to this crate
//! describes the WebSocket channel; the OpenAPI document is generated from these types and
//! the server's routes (`openapi/openapi.json`).
//!
//! Conventions:
//! - Cells are `{"row": r, "col": c}`, row 0 at the top, as in POGEMA and MovingAI (where
//!   x is the column).
//! - Actions use POGEMA's indices: 0 wait, 1 up, 2 down, 3 left, 4 right. Under
//!   `config.motion: "rotate"` robots have a heading (`N`, `E`, `S`, `W`) and actions use
//!   the League of Robot Runners' indices: 0 forward, 1 turn_cw, 2 turn_ccw, 3 wait.
//! - Map rows are strings: `.` free, `#` blocked, `?` never seen (knowledge views only).
//! - Unknown fields in requests are rejected, so a typo never passes silently.

use serde::{Deserialize, Serialize};
use utoipa::{IntoParams, ToSchema};
use uuid::Uuid;

pub mod limits;

/// A grid cell. Row 0 is the top row.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct Pos {
    #[schema(maximum = 4095)]
    pub row: u32,
    #[schema(maximum = 4095)]
    pub col: u32,
}

impl Pos {
    pub fn new(row: u32, col: u32) -> Self {
        Pos { row, col }
    }
}

/// Where a session's map comes from.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(tag = "kind", rename_all = "lowercase", deny_unknown_fields)]
pub enum MapSource {
    /// Inline rows: `.` or `G` free, `#`, `@`, `T` or `O` blocked; all rows equally long.
    Rows {
        #[schema(min_items = 1)]
        rows: Vec<String>,
    },
    /// The text of a MovingAI `.map` file (`type octile` header).
    Movingai { text: String },
    /// A generated map.
    Generate(GeneratorSpec),
}

/// The generator families of the engine.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum Generator {
    /// Independent random obstacles at `density`.
    Random,
    /// A perfect maze with 2-cell corridors and 1-cell walls.
    Maze,
    /// Shelf blocks and aisles filling roughly `width` x `height`.
    Warehouse,
}

/// A generated map: family, size, density (random only) and seed.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct GeneratorSpec {
    pub generator: Generator,
    #[schema(minimum = 1, maximum = 4096)]
    pub width: u32,
    #[schema(minimum = 1, maximum = 4096)]
    pub height: u32,
    /// Obstacle density in `[0, 0.9]` (random maps; ignored by the others).
    #[serde(default)]
    #[schema(minimum = 0.0, maximum = 0.9)]
    pub density: f64,
    #[serde(default)]
    pub seed: u64,
}

/// One robot: its id (chosen by the caller, unique in the session), start and goal.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct AgentSpec {
    /// 1 to 64 characters: letters, digits, `-`, `_`, `.`, `:`.
    #[schema(min_length = 1, max_length = 64, pattern = "^[A-Za-z0-9._:-]{1,64}$")]
    pub id: String,
    pub start: Pos,
    /// A free cell. Agents may share a goal (a station): under `on_target: nothing` the
    /// first to arrive holds it and the others wait near it for their turn.
    pub goal: Pos,
    /// `motion: rotate` only: where it faces at the start (absent = `N`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub heading: Option<Heading>,
}

/// Agents placed by the service: distinct random starts and goals in the largest
/// connected part of the map; ids are `a0`, `a1`, ...
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct RandomFleet {
    pub count: u32,
    #[serde(default)]
    pub seed: u64,
}

/// Who moves the robots.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum World {
    /// An outside controller reports positions and sensing each step (the default).
    #[default]
    External,
    /// The engine's simulator is the world: the service observes and steps it itself.
    Simulated,
}

/// Where the agents' planning knowledge comes from.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum KnowledgeMode {
    /// The session's map is known from the start.
    Full,
    /// Own sensing plus teammates' deltas through the shared map (CHS).
    #[default]
    Shared,
    /// Own sensing only.
    Local,
}

/// What happens when an agent reaches its goal.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum OnTarget {
    /// The agent is done and no longer planned for (until it gets a new goal).
    #[default]
    Finish,
    /// The agent stays active on its goal and may step aside for others.
    Nothing,
    /// Simulated sessions: a new random goal is drawn (lifelong).
    Restart,
}

/// How the robots move.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum Motion {
    /// In four directions with no heading (POGEMA's model): `up`, `down`, `left`,
    /// `right`, `wait`.
    #[default]
    Grid,
    /// Differential drives (the League of Robot Runners' model): each robot has a
    /// `heading`, and its actions are `forward` (one cell the way it faces), `turn_cw`,
    /// `turn_ccw` (a quarter turn in place) and `wait`, each taking a step.
    Rotate,
}

/// Where a robot faces under `motion: rotate`: north is up the map (row - 1), east is
/// right (col + 1).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
pub enum Heading {
    #[default]
    N,
    E,
    S,
    W,
}

/// How an external controller carries out a step's joint action.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum Execution {
    /// Real robots: all move at once, and any of them may fail to move this step (a late
    /// start, a blocked sensor, an e-stop). The joint action stays collision-free whichever
    /// robots fail: no two robots are sent to one cell, none swap, and a move into a cell
    /// that a robot stands on at the start of the step names that robot in its `after`
    /// (carry it out only once that robot has left). The default for external worlds.
    #[default]
    Simultaneous,
    /// POGEMA's `priority` execution: the robots move one at a time in the session's agent
    /// order, and a move into a cell that is still occupied when its turn comes is refused.
    /// For benchmark clients that replay POGEMA's rules.
    Sequential,
}

/// What decides for an agent in policy mode (crowded, looping or without a path).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum CrowdPolicy {
    /// The default: the agent's planner, its moves ranked by progress towards its goal on
    /// a distance that charges for oncoming traffic, ties drawn at random, the conflict
    /// resolved by priority inheritance.
    #[default]
    Planner,
    /// The same, with the learned policy breaking the ties among an agent's best moves
    /// (the paper's network in the loop). It was measured to shorten no episode
    /// (docs/results.md, "The network's part"), and costs time.
    Learned,
}

/// How the learned policy picks an action.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum Sampling {
    /// Draw from the policy's distribution (seeded: reproducible).
    #[default]
    Sample,
    /// The most probable action (deterministic, but prone to oscillate).
    Argmax,
}

/// How a simulated world resolves conflicting moves.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum Collision {
    /// POGEMA's default: agents in index order, later ones wait.
    #[default]
    Priority,
    /// Both agents of a conflict wait.
    BlockBoth,
    /// Conflicts resolved so that as many moves as possible go through.
    Soft,
}

/// A session's planning configuration. Every field has a default.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(default, deny_unknown_fields)]
pub struct SessionConfig {
    /// Observation radius R: windows are (2R+1) x (2R+1). 1..=10.
    #[schema(minimum = 1, maximum = 10)]
    pub obs_radius: u32,
    /// Chebyshev range within which other agents count as near. 1..=10.
    #[schema(minimum = 1, maximum = 10)]
    pub crowd_range: u32,
    /// An agent with more than this many agents near switches to the policy.
    pub crowd_threshold: u32,
    /// Switch to the policy when an agent is back where it was two steps ago.
    pub loop_detection: bool,
    pub knowledge: KnowledgeMode,
    /// Share deltas every this many steps (1 = every step).
    #[schema(minimum = 1, maximum = 10000)]
    pub share_period: u32,
    /// Hear only teammates within this Chebyshev range (absent = everyone).
    #[schema(minimum = 1, maximum = 100000)]
    pub share_range: Option<u32>,
    /// Resolve conflicts in the joint action before it is returned.
    pub shield: bool,
    /// What decides for an agent in policy mode.
    pub crowd_policy: CrowdPolicy,
    /// How the learned policy draws (with `crowd_policy` `learned`).
    pub sampling: Sampling,
    /// Seeds the policy's sampling (and the simulated world's new goals).
    pub seed: u64,
    pub on_target: OnTarget,
    /// Simulated worlds only: the simulator's collision system, which the session also
    /// plans for (so that no proposed move is one the simulator refuses).
    pub collision: Collision,
    /// External worlds only: how the controller carries out the joint action (absent =
    /// `simultaneous`). A simulated world executes by its `collision`.
    pub execution: Option<Execution>,
    /// Simulated worlds: the episode ends after this many steps (absent = the paper's limit
    /// for the map size; 0 = never).
    pub max_steps: Option<u32>,
    /// Simulated worlds: step by themselves every this many milliseconds (absent = only
    /// when asked). 10..=60000.
    #[schema(minimum = 10, maximum = 60000)]
    pub step_interval_ms: Option<u64>,
    /// A deadline for planning one step, milliseconds (absent = none: every step does all
    /// its work). Work that does not fit falls back to cheaper decisions (an agent's last
    /// plan, the Manhattan distance before its first search, the planner instead of the
    /// network), each counted in the step's `budget` and the session's metrics. The
    /// step's answer comes within the budget plus a slack for fusing the observations
    /// and resolving conflicts (see docs/performance.md). With a budget, decisions depend
    /// on the machine's speed. 0.1..=60000.
    #[schema(minimum = 0.1, maximum = 60000)]
    pub step_budget_ms: Option<f64>,
    /// How the robots move: `grid` (four directions, POGEMA) or `rotate` (a heading and
    /// quarter turns, the League of Robot Runners). Under `rotate` every agent has a
    /// `heading` and a turn takes a step.
    pub motion: Motion,
}

impl Default for SessionConfig {
    fn default() -> Self {
        SessionConfig {
            obs_radius: 4,
            crowd_range: 4,
            crowd_threshold: 4,
            loop_detection: true,
            knowledge: KnowledgeMode::Shared,
            share_period: 1,
            share_range: None,
            shield: true,
            crowd_policy: CrowdPolicy::Planner,
            sampling: Sampling::Sample,
            seed: 0,
            on_target: OnTarget::Finish,
            collision: Collision::Priority,
            execution: None,
            max_steps: None,
            step_interval_ms: None,
            step_budget_ms: None,
            motion: Motion::Grid,
        }
    }
}

/// `POST /v1/sessions`: a map, a fleet and a configuration.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct CreateSession {
    /// A label for people (at most 100 characters).
    #[serde(default)]
    #[schema(max_length = 100)]
    pub name: Option<String>,
    #[serde(default)]
    pub world: World,
    pub map: MapSource,
    /// Agents with explicit starts and goals.
    #[serde(default)]
    pub agents: Vec<AgentSpec>,
    /// Agents placed by the service (added after `agents`).
    #[serde(default)]
    pub random_agents: Option<RandomFleet>,
    #[serde(default)]
    pub config: SessionConfig,
}

/// A session in a listing.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct SessionSummary {
    pub id: Uuid,
    pub name: Option<String>,
    pub world: World,
    pub width: u32,
    pub height: u32,
    /// Agents in the session (removed ones excluded).
    pub agents: u32,
    /// Agents on their goal (`finish`: done).
    pub arrived: u32,
    /// Steps taken.
    pub step: u32,
    /// The last accepted `seq` (0 before the first step).
    pub seq: u64,
    pub map_version: u64,
    /// A simulated world whose clock runs by itself.
    pub running: bool,
    /// A simulated episode that is over (all arrived or the step limit).
    pub done: bool,
    /// Seconds since the Unix epoch.
    pub created_at: u64,
}

/// `GET /v1/sessions`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct SessionList {
    pub sessions: Vec<SessionSummary>,
    /// All sessions visible to the caller.
    pub total: u64,
    pub offset: u64,
    pub limit: u64,
}

/// Paging of `GET /v1/sessions` (oldest first).
#[derive(Clone, Debug, Default, Serialize, Deserialize, IntoParams, ToSchema)]
#[serde(default, deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct ListParams {
    /// 0..=1,000,000,000, default 0.
    #[param(minimum = 0, maximum = 1_000_000_000)]
    #[schema(minimum = 0, maximum = 1_000_000_000)]
    pub offset: Option<u64>,
    /// 1..=200, default 50.
    #[param(minimum = 1, maximum = 200)]
    #[schema(minimum = 1, maximum = 200)]
    pub limit: Option<u64>,
}

/// Who chose an agent's executed action (in a step's answer), or the mode its reason puts
/// it in (in an agent's state and a `mode_switch`: `planner` or `policy`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum Mode {
    /// The agent's planner chose the executed action: its D* Lite plan's next move (a wait
    /// where its window shows a robot in that cell). `reason` is `dstar`.
    Planner,
    /// The agent is in policy mode (crowded, looping or without a path; `reason` says
    /// which) and its own proposal was carried out: its best move by the progress
    /// ranking, or with `crowd_policy` `learned` the move the network drew.
    Policy,
    /// The fleet's conflict resolution chose it instead of the agent's own proposal:
    /// priority inheritance (ranking the agent's moves by progress towards its goal, on a
    /// distance that charges for oncoming traffic, the network breaking ties in policy
    /// mode), or with inheritance off the shield's wait. `shielded` is then true; `reason`
    /// still says whether the agent was planning or in policy mode.
    Inheritance,
    /// The never-stuck fallback: the agent is in a group that made no progress, and a
    /// complete search (LaCAM on the known map) drives it until the group is free, or
    /// holds it while the search runs. `reason` is `stall`.
    Fallback,
}

/// Why an agent is in its mode.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum Reason {
    /// Not crowded, not looping, a path exists.
    Dstar,
    /// More than `crowd_threshold` agents within `crowd_range`.
    Crowded,
    /// Back where it was two steps ago, having moved in between (a robot that waits, for
    /// its first plan or behind another robot, is not looping).
    Loop,
    /// No path to the goal on what the agent knows.
    NoPath,
    /// In a stalled group: no nearer its goal for 8 steps, with the robots around it
    /// (mode `fallback`).
    Stall,
}

/// One agent as the session knows it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct AgentState {
    pub id: String,
    /// The last reported (external) or simulated position.
    pub position: Pos,
    pub goal: Pos,
    /// Still being planned for (`finish` turns an arrived agent inactive).
    pub active: bool,
    /// `motion: rotate`: where it faces (absent under `grid`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub heading: Option<Heading>,
    /// On its goal now (or, under `finish`, arrived).
    pub arrived: bool,
    /// The mode of its last decision (absent before the first step).
    pub mode: Option<Mode>,
    pub reason: Option<Reason>,
    /// The planned path from its position, at most 32 cells: its D* Lite plan, the
    /// shortest path on what it knows (agents ignored; a step may leave it for a lane with
    /// less oncoming traffic).
    pub path: Vec<Pos>,
}

/// `GET /v1/sessions/{id}`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct SessionState {
    pub session: SessionSummary,
    pub config: SessionConfig,
    pub agents: Vec<AgentState>,
}

/// One agent's report in a step.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct AgentReport {
    pub id: String,
    /// Where the robot is now: its last position or a neighbour of it.
    pub position: Pos,
    /// What it senses: 2R+1 rows of 2R+1 characters centred on it (`.` free, `#` blocked,
    /// `?` not sensed). Cells outside the map are ignored.
    #[serde(default)]
    pub window: Option<Vec<String>>,
    /// A new goal (a lifelong controller's next task), applied before this step is
    /// planned, with the checks of `PUT .../agents/{agent}/goal`: one round trip a step.
    #[serde(default)]
    pub goal: Option<Pos>,
    /// The controller holds this robot this step (paused, charging, an e-stop): it is
    /// planned standing still, nobody is sent into its cell, and it is not taken for a
    /// looping robot. Its action is `wait`.
    #[serde(default)]
    pub hold: bool,
    /// `motion: rotate`: where it faces now (absent = where the last answer turned it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub heading: Option<Heading>,
}

/// A cell found blocked or free (a dynamic obstacle appearing or going away).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct CellUpdate {
    #[schema(maximum = 4095)]
    pub row: u32,
    #[schema(maximum = 4095)]
    pub col: u32,
    pub blocked: bool,
}

/// `POST /v1/sessions/{id}/step`.
///
/// External worlds: every active agent reports its position (agents not listed are taken
/// to stand still). Simulated worlds: no reports; the service observes its simulator.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct StepRequest {
    /// Contiguous per session: the first step is 1 and each next one is the last accepted
    /// `seq` + 1. Repeating the last `seq` with the same body returns the same response
    /// without stepping again; any other `seq` (older, or skipping ahead) is refused with
    /// 409, and the problem document names the `seq` expected.
    #[schema(minimum = 1)]
    pub seq: u64,
    #[serde(default)]
    pub agents: Vec<AgentReport>,
    /// Cells found changed, applied before planning (external: to the knowledge;
    /// simulated: to the true map, deferred while a robot stands there).
    #[serde(default)]
    pub cells: Vec<CellUpdate>,
}

/// One agent's decision.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct AgentAction {
    pub id: String,
    /// POGEMA index: 0 wait, 1 up, 2 down, 3 left, 4 right. Under `motion: rotate`,
    /// LoRR's: 0 forward, 1 turn_cw, 2 turn_ccw, 3 wait.
    pub action: u8,
    /// `wait`, `up`, `down`, `left` or `right`; under `motion: rotate` `forward`,
    /// `turn_cw`, `turn_ccw` or `wait`.
    pub action_name: String,
    /// `motion: rotate`: where the robot faces once the action is done.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub heading: Option<Heading>,
    /// The cell the action leads to.
    pub next: Pos,
    pub mode: Mode,
    pub reason: Reason,
    /// The executed action differs from what the agent's chooser (its planner, or the
    /// policy) proposed: the conflict resolution overrode it (`mode` is `inheritance`).
    pub shielded: bool,
    /// `simultaneous` execution: the robots that stand in the cell this move enters at the
    /// start of the step. Carry the move out only once they have left (an action
    /// dependency): a robot that fails to move then holds up the ones queued behind it
    /// instead of being driven into. Empty when the cell is free, and under `sequential`
    /// execution and in simulated worlds.
    #[serde(default)]
    pub after: Vec<String>,
}

/// The answer to a step.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct StepResponse {
    pub seq: u64,
    /// Steps taken by the session after this one.
    pub step: u32,
    /// The shared map's version after fusing this step's observations.
    pub map_version: u64,
    /// One per active agent.
    pub actions: Vec<AgentAction>,
    /// Agents that reached their goal in this step (simulated) or reported standing on
    /// it (external).
    pub arrived: Vec<String>,
    /// Every agent has arrived (or a simulated episode hit its step limit).
    pub done: bool,
    /// With `config.step_budget_ms`: what the budget made this step fall back to.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub budget: Option<BudgetFallbacks>,
}

/// What a step budget made planning fall back to: for one step, or summed over a
/// session's steps (agent-steps, tables and tests).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
pub struct BudgetFallbacks {
    /// Steps planned under the budget (one step: 1).
    pub budgeted_steps: u64,
    /// Of those, steps whose work did not all fit (one step: 0 or 1).
    pub cut_steps: u64,
    /// Agents that followed their last plan without repairing it.
    pub kept_plan: u64,
    /// Agents not searched for yet, moved by the Manhattan distance on what is known.
    pub no_plan: u64,
    /// Agents in policy mode that took the planner's best move instead of the network's.
    pub no_network: u64,
    /// Contraflow tables due for a rebuild and postponed.
    pub flow_postponed: u64,
    /// Swap tests (a corridor's back-off) skipped.
    pub swap_skipped: u64,
}

/// `POST /v1/sessions/{id}/agents`: more agents.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct AddAgents {
    pub agents: Vec<AgentSpec>,
}

/// `PUT /v1/sessions/{id}/agents/{agent}/goal`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct NewGoal {
    pub goal: Pos,
}

/// `POST /v1/sessions/{id}/cells`: cells found changed outside a step.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct CellUpdates {
    pub cells: Vec<CellUpdate>,
}

/// What a change of the fleet or map did.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct ChangeAck {
    pub map_version: u64,
    pub agents: u32,
}

/// `PUT /v1/sessions/{id}/clock`: run or pause a simulated world.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct Clock {
    pub running: bool,
    /// 10..=60000; absent keeps the current interval (default 200).
    #[serde(default)]
    #[schema(minimum = 10, maximum = 60000)]
    pub interval_ms: Option<u64>,
}

/// `?since=` of `GET /v1/sessions/{id}/map`.
#[derive(Clone, Debug, Default, Serialize, Deserialize, IntoParams, ToSchema)]
#[serde(default, deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct MapParams {
    /// Return the deltas after this version instead of a snapshot.
    pub since: Option<u64>,
}

/// The shared map: a snapshot or the deltas since a version.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(tag = "kind", rename_all = "lowercase")]
pub enum MapView {
    Snapshot(MapSnapshot),
    Deltas(MapDeltas),
}

/// The whole map as the fleet knows it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct MapSnapshot {
    pub version: u64,
    pub width: u32,
    pub height: u32,
    /// `.` known free, `#` known blocked, `?` never seen.
    pub known: Vec<String>,
    /// Simulated worlds: the true map (`.` and `#`).
    pub truth: Option<Vec<String>>,
}

/// Map changes after `since`, oldest first (a cell may appear more than once).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct MapDeltas {
    pub since: u64,
    pub version: u64,
    pub deltas: Vec<CellUpdate>,
}

/// `GET /v1/sessions/{id}/metrics`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct SessionMetrics {
    pub steps: u32,
    /// Goals reached (an agent given a new goal can arrive again).
    pub arrivals: u64,
    /// Agent-steps decided in each mode and reason.
    pub dstar_steps: u64,
    pub crowded_steps: u64,
    pub loop_steps: u64,
    pub no_path_steps: u64,
    /// Agent-steps the never-stuck fallback drove (mode `fallback`, reason `stall`).
    #[serde(default)]
    pub stall_steps: u64,
    pub shield_interventions: u64,
    pub policy_inferences: u64,
    /// Shared-map deltas broadcast by agents, and their bytes.
    pub deltas_sent: u64,
    pub delta_bytes: u64,
    /// What syncing the whole map to every agent each round would have cost.
    pub full_sync_bytes: u64,
    pub map_version: u64,
    /// Planning time per step: mean and worst, milliseconds.
    pub step_ms_mean: f64,
    pub step_ms_max: f64,
    /// With `config.step_budget_ms`: the fallbacks of every step since the session was
    /// created or recovered (counted again from there).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub budget: Option<BudgetFallbacks>,
    /// Simulated worlds: the episode's metrics (as `chs bench` reports them).
    pub episode: Option<serde_json::Value>,
}

/// `/healthz` and `/readyz`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct Health {
    pub status: String,
    pub version: String,
    pub sessions: u64,
    pub model: String,
}

/// An error, as `application/problem+json` (RFC 9457).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct Problem {
    /// A URI naming the kind of problem (`about:blank` or `urn:chs:...`).
    #[serde(rename = "type")]
    pub kind: String,
    pub title: String,
    pub status: u16,
    /// What was wrong, in words.
    pub detail: String,
    /// The offending field as a JSON path (`agents[3].position`), when one is to blame.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub field: Option<String>,
    /// The agent the problem is about, when there is one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub agent: Option<String>,
}

/// Messages a client sends on the session WebSocket.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
pub enum ClientMessage {
    /// A controller's step (the same body as `POST .../step`); answered by `step_result`
    /// or `error`.
    Step(StepRequest),
    /// Start receiving events. With `since_seq`, the results of later steps still held
    /// are replayed first; otherwise a `snapshot` comes first.
    Subscribe {
        #[serde(default)]
        since_seq: Option<u64>,
    },
    /// Ask for a fresh `snapshot` (after `lagged`).
    Resync,
    /// Run or pause a simulated world (as `PUT .../clock`).
    Clock(Clock),
    /// Step a simulated world once (the next `seq`).
    Tick,
    /// Application-level keep-alive; answered by `pong`.
    Ping {
        #[serde(default)]
        nonce: Option<u64>,
    },
}

/// Messages the service sends on the session WebSocket.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum ServerMessage {
    /// First message on every socket.
    Hello {
        session: SessionSummary,
        protocol: u32,
    },
    /// The whole state: sent on `subscribe` and `resync`.
    Snapshot {
        state: SessionState,
        map: MapSnapshot,
    },
    /// A step was taken (by anyone: this socket, another one, REST or the clock).
    StepResult {
        result: StepResponse,
        /// Every agent after the step.
        agents: Vec<AgentState>,
    },
    /// The shared map changed.
    MapDelta(MapDeltas),
    Arrival {
        agent: String,
        step: u32,
    },
    /// An agent changed mode.
    ModeSwitch {
        agent: String,
        step: u32,
        mode: Mode,
        reason: Reason,
    },
    /// Agents were added or removed, or a goal changed.
    FleetChanged {
        agents: Vec<AgentState>,
    },
    /// A simulated world's clock started or stopped.
    ClockChanged {
        running: bool,
        interval_ms: u64,
    },
    /// This socket fell behind and `missed` events were dropped; send `resync`.
    Lagged {
        missed: u64,
    },
    /// An answer to a message that failed.
    Error {
        problem: Problem,
    },
    Pong {
        #[serde(default)]
        nonce: Option<u64>,
    },
    /// The session was deleted; the socket closes.
    SessionClosed,
}

/// The WebSocket protocol version sent in `hello`.
pub const PROTOCOL_VERSION: u32 = 1;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_fill_a_minimal_create() {
        let c: CreateSession = serde_json::from_str(
            r#"{"map":{"kind":"rows","rows":["..",".."]},"agents":[{"id":"r1","start":{"row":0,"col":0},"goal":{"row":1,"col":1}}]}"#,
        )
        .unwrap();
        assert_eq!(c.world, World::External);
        assert_eq!(c.config, SessionConfig::default());
        assert_eq!(c.agents[0].goal, Pos::new(1, 1));
    }

    #[test]
    fn unknown_fields_are_refused() {
        let e = serde_json::from_str::<StepRequest>(r#"{"seq":1,"agnts":[]}"#).unwrap_err();
        assert!(e.to_string().contains("agnts"), "{e}");
    }

    #[test]
    fn messages_are_tagged() {
        let m: ClientMessage = serde_json::from_str(r#"{"type":"step","seq":3}"#).unwrap();
        assert_eq!(
            m,
            ClientMessage::Step(StepRequest {
                seq: 3,
                agents: vec![],
                cells: vec![]
            })
        );
        let s = serde_json::to_value(ServerMessage::Lagged { missed: 4 }).unwrap();
        assert_eq!(s, serde_json::json!({"type": "lagged", "missed": 4}));
        let g: MapSource = serde_json::from_str(
            r#"{"kind":"generate","generator":"maze","width":20,"height":20,"seed":3}"#,
        )
        .unwrap();
        assert!(matches!(
            g,
            MapSource::Generate(GeneratorSpec {
                generator: Generator::Maze,
                ..
            })
        ));
    }
}
