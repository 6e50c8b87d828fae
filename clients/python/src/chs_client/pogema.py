"""Play POGEMA episodes through a running chs service.

It exists so that a researcher can put chs beside the field's methods on POGEMA's own
environments and metrics: the episode is generated, executed and scored by `pogema`
(1.4.0 from PyPI), while chs only plans, as an external session driven step by step.

How POGEMA maps onto a chs session (checked against pogema 1.4.0's source):

- Coordinates: POGEMA's (x, y) is (row, col), and its grid carries an artificial border
  of `obs_radius` cells. `grid.get_obstacles(ignore_borders=True)`,
  `get_agents_xy(ignore_borders=True)` and `get_targets_xy(ignore_borders=True)` give the
  map's own coordinates, which are chs's. (`get_*_xy_relative()` are offsets from each
  agent's start, what the `POMAPF` observation shows; the adapter does not need them.)
- Actions: `GridConfig.MOVES = [[0,0], [-1,0], [1,0], [0,-1], [0,1]]`, i.e. 0 wait,
  1 up, 2 down, 3 left, 4 right on (row, col): the same indices as chs, so an action is
  passed through unchanged (`ACTION_MAP` is the identity and is checked at run time).
- Execution: POGEMA's default `collision_system='priority'` moves agents one at a time
  in index order, so the session is created with `config.execution = "sequential"` by
  default, and POGEMA executes every move. With `execution="simultaneous"` (real robots
  that all move at once) the adapter executes the plan itself, as a fleet would
  (`execute_simultaneous`): a move with `after` waits until every robot it names leaves
  this step, a robot fails to move with probability `delay` (and holds up whoever
  follows it), and every collision is counted: two robots into one cell, a robot into
  the cell of one that stays, or two swapping. What it lets move goes to POGEMA with
  `collision_system='soft'` underneath, which changes nothing of a collision-free step.
- Windows: each step every active agent reports its position and the (2R+1)^2 window of
  the obstacle grid it sees (`grid.get_obstacles_for_agent(i)`, POGEMA's observation
  channel 0), so chs's shared map is fused from what the agents observe.
- `on_target='finish'`: POGEMA hides an agent that reaches its goal (`is_active` False,
  it leaves the occupancy). chs keeps an arrived robot as an obstacle, so the adapter
  DELETEs it from the session before the next step: that is how a POGEMA client models
  vanishing.
- `on_target='restart'` (lifelong): POGEMA draws the agent's next target as soon as it
  is on its goal. External chs sessions do not draw goals themselves (`restart` is for
  simulated worlds), so the session runs with `on_target='nothing'` and each new target
  travels in the next step report's `goal`.
- Metrics are POGEMA's own (`infos[0]['metrics']` at the episode's end): `CSR`, `ISR`,
  `ep_length` for `finish`; `avg_throughput` for `restart`; `CSR`, `ISR`, `ep_length`,
  `SoC`, `makespan` for `nothing`.
"""

from __future__ import annotations

import random
import time
import warnings
from dataclasses import dataclass, field
from typing import Any, Dict, List, Optional, Tuple

from .client import Client
from .types import AgentReport, AgentSpec, Pos

#: chs action index -> POGEMA action index. Both use (wait, up, down, left, right) on
#: (row, col); `check_action_order` verifies this against the installed pogema.
ACTION_MAP: Tuple[int, ...] = (0, 1, 2, 3, 4)
_CHS_MOVES = ((0, 0), (-1, 0), (1, 0), (0, -1), (0, 1))


def check_action_order(grid_config: Any) -> None:
    """Raise if the installed pogema's MOVES do not match chs's actions under ACTION_MAP."""
    moves = [tuple(m) for m in grid_config.MOVES]
    for chs_action, pogema_action in enumerate(ACTION_MAP):
        if moves[pogema_action] != _CHS_MOVES[chs_action]:
            raise RuntimeError(f"pogema's MOVES {moves} do not match chs's actions "
                               f"{list(_CHS_MOVES)}: update chs_client.pogema.ACTION_MAP")


@dataclass
class EpisodeResult:
    """What one episode gave: POGEMA's metrics, and how the service behaved."""

    metrics: Dict[str, float]          # POGEMA's own, from infos[0]['metrics']
    steps: int                         # env steps taken
    session_id: str
    on_target: str
    service: Dict[str, Any] = field(default_factory=dict)   # GET .../metrics at the end
    removed: List[str] = field(default_factory=list)        # agents DELETEd (finish)
    goals_sent: int = 0                                     # new goals in reports (restart)
    disagreements: int = 0   # agent-steps where POGEMA's move differed from chs's `next`
    # `simultaneous` only (the adapter's executor):
    collisions: int = 0      # moves into a cell another robot entered, stayed on or swapped
    failed_moves: int = 0    # moves that did not happen (the `delay` draw)
    held_moves: int = 0      # moves held by `after` (a named robot did not leave)
    wall_s: float = 0.0


@dataclass
class Executed:
    """One step as the adapter's `simultaneous` executor carried it out."""

    actions: List[int]       # what each robot did (0 where it stayed)
    collisions: int
    failed: int
    held: int


def execute_simultaneous(positions: List[Tuple[int, int]], actions: List[int],
                         after: List[List[int]], failed: List[bool],
                         present: Optional[List[bool]] = None) -> Executed:
    """Carries out one joint action as robots that all move at once do.

    `positions[i]` is robot i's cell, `actions[i]` its chs action (0 for a robot not in
    the step), `after[i]` the robots (indices) that must leave the cell it enters before
    it moves, `failed[i]` whether robot i fails to move this step, `present[i]` whether
    it is on the floor at all (default: every robot; one that left occupies nothing). A move happens when
    its robot did not fail and every robot it waits for moves (to a fixed point: a failed
    robot holds the whole train behind it). Among the moves that happen, a collision is
    two robots entering one cell, a robot entering the cell of one that stays, or two
    robots swapping cells; each is counted once per robot that collides, and those robots
    stay (what POGEMA's `soft` rule would do).
    """
    n = len(positions)
    present = present if present is not None else [True] * n
    target = [positions[i] if actions[i] == 0 else
              (positions[i][0] + _CHS_MOVES[actions[i]][0],
               positions[i][1] + _CHS_MOVES[actions[i]][1]) for i in range(n)]
    moves = [actions[i] != 0 and not failed[i] for i in range(n)]
    nfailed = sum(1 for i in range(n) if actions[i] != 0 and failed[i])
    held = [False] * n
    changed = True
    while changed:
        changed = False
        for i in range(n):
            if moves[i] and any(not moves[j] for j in after[i]):
                moves[i], held[i], changed = False, True, True
    at = {positions[i]: i for i in range(n) if present[i]}
    collided = [False] * n
    into: Dict[Tuple[int, int], List[int]] = {}
    for i in range(n):
        if moves[i]:
            into.setdefault(target[i], []).append(i)
    for cell, who in into.items():
        j = at.get(cell)
        stays = j is not None and not moves[j]
        swap = j is not None and moves[j] and target[j] == positions[who[0]] and len(who) == 1
        if len(who) > 1 or stays or swap:
            for i in who:
                collided[i] = True
    done = [actions[i] if moves[i] and not collided[i] else 0 for i in range(n)]
    return Executed(actions=done, collisions=sum(collided), failed=nfailed,
                    held=sum(held))


def _grid(env: Any) -> Any:
    grid = getattr(env.unwrapped, "grid", None)
    if grid is None:
        raise RuntimeError("the pogema env has no grid: call env.reset() first, and pass "
                           "a plain pogema_v0 env (integration=None)")
    return grid


def _rows(obstacles: Any) -> List[str]:
    return ["".join("#" if int(v) else "." for v in row) for row in obstacles]


def _window(grid: Any, i: int) -> List[str]:
    return _rows(grid.get_obstacles_for_agent(i))


def agent_id(i: int) -> str:
    """The chs id of POGEMA agent i."""
    return f"a{i}"


def play(env: Any, client: Client, *, seed: Optional[int] = None,
         execution: str = "sequential", known_map: bool = True,
         config: Optional[Dict[str, Any]] = None, name: Optional[str] = None,
         keep_session: bool = False, retries: int = 3, delay: float = 0.0,
         delay_seed: Optional[int] = None) -> EpisodeResult:
    """Reset `env` (a `pogema_v0(GridConfig(...))`), play one episode with chs choosing
    every action, and return POGEMA's metrics.

    `known_map`: give chs the map's obstacles up front as the session's floor plan (the
    default, as a warehouse controller would); False sends an all-free floor plan of the
    same size so that chs knows only what the agents' windows reveal, as in POGEMA's
    partial observability. `config` adds to the session's config (`knowledge`,
    `crowd_threshold`, `seed`, ...). The session is deleted at the end unless
    `keep_session`.

    `execution="simultaneous"` executes each step with `execute_simultaneous` (the env
    must use `collision_system='soft'`); `delay` is then the probability that a robot
    fails to move in a step (drawn from `delay_seed`, else the episode's seed).
    """
    t0 = time.monotonic()
    gc = env.unwrapped.grid_config
    check_action_order(gc)
    if gc.integration is not None:
        raise ValueError(f"play() needs pogema's plain multi-agent env (integration=None), "
                         f"got integration={gc.integration!r}")
    if execution not in ("sequential", "simultaneous"):
        raise ValueError(f"execution is 'sequential' or 'simultaneous', got {execution!r}")
    if execution == "sequential" and gc.collision_system != "priority":
        warnings.warn(f"collision_system={gc.collision_system!r}: chs's `sequential` "
                      f"execution plans for POGEMA's `priority` rule, so some of its moves "
                      f"may be refused by {gc.collision_system!r}", stacklevel=2)
    if execution == "simultaneous" and gc.collision_system != "soft":
        raise ValueError(f"execution='simultaneous' is carried out by the adapter on top of "
                         f"POGEMA's 'soft' collision system (which lets every collision-free "
                         f"move through); create the env with collision_system='soft', not "
                         f"{gc.collision_system!r}")
    if not 0.0 <= delay < 1.0:
        raise ValueError(f"delay is a probability in [0, 1), got {delay}")
    if delay > 0 and execution != "simultaneous":
        raise ValueError("delay is for execution='simultaneous' (POGEMA executes sequential "
                         "steps itself)")
    rng = random.Random(delay_seed if delay_seed is not None else seed)
    if not 1 <= gc.obs_radius <= 10:
        raise ValueError(f"chs accepts obs_radius 1..10, the env has {gc.obs_radius}")
    on_target = gc.on_target
    env.reset(seed=seed)
    grid = _grid(env)
    n = gc.num_agents

    obstacles = grid.get_obstacles(ignore_borders=True)
    rows = _rows(obstacles) if known_map else ["." * len(obstacles[0])] * len(obstacles)
    starts = grid.get_agents_xy(ignore_borders=True)
    targets = [tuple(t) for t in grid.get_targets_xy(ignore_borders=True)]
    cfg: Dict[str, Any] = {
        "obs_radius": gc.obs_radius,
        "on_target": "nothing" if on_target == "restart" else on_target,
        "execution": execution,
    }
    if gc.seed is not None:
        cfg["seed"] = int(gc.seed)
    cfg.update(config or {})
    state = client.create_session(
        rows, [AgentSpec(agent_id(i), Pos.of(starts[i]), Pos.of(targets[i])) for i in range(n)],
        config=cfg, name=name or f"pogema {gc.height}x{gc.width} {n} agents {on_target}",
        retries=retries)
    sid = state.id
    sent_goal = list(targets)
    result = EpisodeResult(metrics={}, steps=0, session_id=sid, on_target=on_target)
    in_session = [True] * n
    seq = 0
    try:
        while True:
            positions = grid.get_agents_xy(ignore_borders=True)
            targets = [tuple(t) for t in grid.get_targets_xy(ignore_borders=True)]
            # finish: POGEMA hid the agents that arrived; they vanish from the session too.
            for i in range(n):
                if in_session[i] and not grid.is_active[i]:
                    client.remove_agent(sid, agent_id(i))
                    in_session[i] = False
                    result.removed.append(agent_id(i))
            reports = []
            for i in range(n):
                if not in_session[i]:
                    continue
                goal = None
                if targets[i] != sent_goal[i]:
                    goal = Pos.of(targets[i])
                    sent_goal[i] = targets[i]
                    result.goals_sent += 1
                reports.append(AgentReport(agent_id(i), Pos.of(positions[i]),
                                           window=_window(grid, i), goal=goal))
            seq += 1
            answer = client.step(sid, seq, reports, retries=retries).by_id()
            actions = [0] * n
            after: List[List[int]] = [[] for _ in range(n)]
            expected: Dict[int, Pos] = {}
            for i in range(n):
                a = answer.get(agent_id(i))
                if a is not None and in_session[i]:
                    actions[i] = ACTION_MAP[a.action]
                    after[i] = [int(k[1:]) for k in a.after]
                    expected[i] = a.next
            if execution == "simultaneous":
                failed = [delay > 0 and rng.random() < delay for _ in range(n)]
                done = execute_simultaneous([tuple(positions[i]) for i in range(n)], actions,
                                            after, failed, present=in_session)
                result.collisions += done.collisions
                result.failed_moves += done.failed
                result.held_moves += done.held
                for i in expected:
                    if done.actions[i] == 0:
                        expected[i] = Pos.of(positions[i])
                actions = done.actions
            _, _, terminated, truncated, infos = env.step(actions)
            result.steps += 1
            after_step = grid.get_agents_xy(ignore_borders=True)
            result.disagreements += sum(1 for i, p in expected.items()
                                        if Pos.of(after_step[i]) != p)
            if all(terminated) or all(truncated):
                result.metrics = dict(infos[0].get("metrics", {}))
                break
        result.service = client.metrics(sid)
    finally:
        if not keep_session:
            try:
                client.delete_session(sid)
            except Exception:  # the episode's outcome matters more than the clean-up
                pass
    result.wall_s = time.monotonic() - t0
    return result
