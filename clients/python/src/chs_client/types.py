"""Typed dataclasses for the chs wire types this client sends and reads.

They mirror the schemas of `openapi/openapi.json` (generated from `api/src/lib.rs`), so
that a controller written in Python gets attribute access and type hints instead of
nested dicts. Each has `from_dict` (tolerant: unknown fields are kept in `extra`, so a
newer server does not break an older client) and, where the client sends it, `to_dict`
(which leaves out absent optional fields, as the server expects). String enums (`mode`,
`reason`, `world`, ...) stay plain strings for the same reason.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Dict, List, Optional, Sequence, Tuple, Union

#: POGEMA's action indices, which chs uses too: 0 wait, 1 up, 2 down, 3 left, 4 right.
ACTIONS: Tuple[str, ...] = ("wait", "up", "down", "left", "right")
#: The (row, col) offset of each action.
MOVES: Tuple[Tuple[int, int], ...] = ((0, 0), (-1, 0), (1, 0), (0, -1), (0, 1))
#: Robots that turn (`config.motion: "rotate"`): LoRR's action indices, 0 forward,
#: 1 turn_cw, 2 turn_ccw, 3 wait.
COMMANDS: Tuple[str, ...] = ("forward", "turn_cw", "turn_ccw", "wait")
#: Headings clockwise from north, and the (row, col) offset of `forward` for each.
HEADINGS: Tuple[str, ...] = ("N", "E", "S", "W")
AHEAD: Dict[str, Tuple[int, int]] = {"N": (-1, 0), "E": (0, 1), "S": (1, 0), "W": (0, -1)}


def turned(heading: str, command: str) -> str:
    """The heading after `command` (`turn_cw`, `turn_ccw`; others keep it)."""
    k = HEADINGS.index(heading)
    if command == "turn_cw":
        return HEADINGS[(k + 1) % 4]
    if command == "turn_ccw":
        return HEADINGS[(k + 3) % 4]
    return heading


def _known(d: Dict[str, Any], names: Sequence[str]) -> Dict[str, Any]:
    return {k: v for k, v in d.items() if k not in names}


@dataclass(frozen=True)
class Pos:
    """A grid cell, (row, col); row 0 is the top row."""

    row: int
    col: int

    @classmethod
    def from_dict(cls, d: Dict[str, Any]) -> "Pos":
        return cls(int(d["row"]), int(d["col"]))

    @classmethod
    def of(cls, p: "PosLike") -> "Pos":
        """A Pos from a Pos, a {"row", "col"} dict or a (row, col) pair."""
        if isinstance(p, Pos):
            return p
        if isinstance(p, dict):
            return cls.from_dict(p)
        row, col = p
        return cls(int(row), int(col))

    def to_dict(self) -> Dict[str, int]:
        return {"row": self.row, "col": self.col}

    def moved(self, action: int) -> "Pos":
        dr, dc = MOVES[action]
        return Pos(self.row + dr, self.col + dc)


PosLike = Union[Pos, Dict[str, Any], Tuple[int, int], List[int]]


@dataclass
class AgentSpec:
    """One robot of a new session or of `POST .../agents`: its id, start and goal, and
    (robots that turn, `config.motion: "rotate"`) its first heading, `N`, `E`, `S` or `W`.

    Robots may share a goal (a station): under `on_target="nothing"` the first to arrive
    holds it and the others wait near it for their turn (docs/shared-goals.md)."""

    id: str
    start: Pos
    goal: Pos
    heading: Optional[str] = None

    def to_dict(self) -> Dict[str, Any]:
        d: Dict[str, Any] = {"id": self.id, "start": Pos.of(self.start).to_dict(),
                             "goal": Pos.of(self.goal).to_dict()}
        if self.heading is not None:
            d["heading"] = self.heading
        return d


@dataclass
class AgentReport:
    """One robot's report in a step: where it is, what it senses, optionally its next
    goal (lifelong controllers: one round trip a step), whether it is held, and (robots
    that turn) where it faces."""

    id: str
    position: Pos
    window: Optional[List[str]] = None
    goal: Optional[Pos] = None
    hold: bool = False
    heading: Optional[str] = None

    def to_dict(self) -> Dict[str, Any]:
        d: Dict[str, Any] = {"id": self.id, "position": Pos.of(self.position).to_dict()}
        if self.window is not None:
            d["window"] = list(self.window)
        if self.goal is not None:
            d["goal"] = Pos.of(self.goal).to_dict()
        if self.hold:
            d["hold"] = True
        if self.heading is not None:
            d["heading"] = self.heading
        return d


@dataclass
class CellUpdate:
    """A cell found changed (blocked or freed), reported with a step or `POST .../cells`."""

    row: int
    col: int
    blocked: bool

    def to_dict(self) -> Dict[str, Any]:
        return {"row": self.row, "col": self.col, "blocked": self.blocked}


@dataclass
class AgentAction:
    """One robot's decision: `action` (POGEMA index; for robots that turn LoRR's, see
    `COMMANDS`), the cell it leads to, who chose it (`mode`), why, whether the shield
    changed it, `after`: under `simultaneous` execution the robots that must have left the
    entered cell before this move, and `heading`: for robots that turn, where it faces
    once the action is done."""

    id: str
    action: int
    action_name: str
    next: Pos
    mode: str
    reason: str
    shielded: bool
    after: List[str] = field(default_factory=list)
    heading: Optional[str] = None
    extra: Dict[str, Any] = field(default_factory=dict)

    @classmethod
    def from_dict(cls, d: Dict[str, Any]) -> "AgentAction":
        names = ("id", "action", "action_name", "next", "mode", "reason", "shielded", "after",
                 "heading")
        return cls(id=d["id"], action=int(d["action"]), action_name=d["action_name"],
                   next=Pos.from_dict(d["next"]), mode=d["mode"], reason=d["reason"],
                   shielded=bool(d["shielded"]), after=list(d.get("after") or []),
                   heading=d.get("heading"), extra=_known(d, names))


@dataclass
class StepResponse:
    """The answer to a step: one action per active robot."""

    seq: int
    step: int
    map_version: int
    actions: List[AgentAction]
    arrived: List[str]
    done: bool
    raw: Dict[str, Any] = field(default_factory=dict, repr=False)

    @classmethod
    def from_dict(cls, d: Dict[str, Any]) -> "StepResponse":
        return cls(seq=int(d["seq"]), step=int(d["step"]), map_version=int(d["map_version"]),
                   actions=[AgentAction.from_dict(a) for a in d["actions"]],
                   arrived=list(d["arrived"]), done=bool(d["done"]), raw=d)

    def by_id(self) -> Dict[str, AgentAction]:
        """The actions keyed by robot id."""
        return {a.id: a for a in self.actions}


@dataclass
class AgentState:
    """One robot as the session knows it (`GET /v1/sessions/{id}`, stream events)."""

    id: str
    position: Pos
    goal: Pos
    active: bool
    arrived: bool
    path: List[Pos]
    mode: Optional[str] = None
    reason: Optional[str] = None
    heading: Optional[str] = None
    extra: Dict[str, Any] = field(default_factory=dict)

    @classmethod
    def from_dict(cls, d: Dict[str, Any]) -> "AgentState":
        names = ("id", "position", "goal", "active", "arrived", "path", "mode", "reason",
                 "heading")
        return cls(id=d["id"], position=Pos.from_dict(d["position"]),
                   goal=Pos.from_dict(d["goal"]), active=bool(d["active"]),
                   arrived=bool(d["arrived"]), path=[Pos.from_dict(p) for p in d["path"]],
                   mode=d.get("mode"), reason=d.get("reason"), heading=d.get("heading"),
                   extra=_known(d, names))


@dataclass
class SessionSummary:
    """A session in a listing, in `hello` and in `GET /v1/sessions/{id}`."""

    id: str
    world: str
    width: int
    height: int
    agents: int
    arrived: int
    step: int
    seq: int
    map_version: int
    running: bool
    done: bool
    created_at: int
    name: Optional[str] = None
    extra: Dict[str, Any] = field(default_factory=dict)

    @classmethod
    def from_dict(cls, d: Dict[str, Any]) -> "SessionSummary":
        ints = ("width", "height", "agents", "arrived", "step", "seq", "map_version",
                "created_at")
        names = ("id", "world", "running", "done", "name") + ints
        return cls(id=d["id"], world=d["world"], running=bool(d["running"]),
                   done=bool(d["done"]), name=d.get("name"),
                   extra=_known(d, names), **{k: int(d[k]) for k in ints})


@dataclass
class SessionState:
    """`GET /v1/sessions/{id}` and the answer to a create: summary, config, robots."""

    session: SessionSummary
    config: Dict[str, Any]
    agents: List[AgentState]

    @classmethod
    def from_dict(cls, d: Dict[str, Any]) -> "SessionState":
        return cls(session=SessionSummary.from_dict(d["session"]), config=dict(d["config"]),
                   agents=[AgentState.from_dict(a) for a in d["agents"]])

    @property
    def id(self) -> str:
        return self.session.id


@dataclass
class ChangeAck:
    """What a fleet or map change did: the map version and the number of robots after it."""

    map_version: int
    agents: int

    @classmethod
    def from_dict(cls, d: Dict[str, Any]) -> "ChangeAck":
        return cls(map_version=int(d["map_version"]), agents=int(d["agents"]))


# --- WebSocket events (typed form of the ServerMessage union) ---------------------------

@dataclass
class ServerEvent:
    """Any ServerMessage; `type` is its tag and `raw` the whole message."""

    type: str
    raw: Dict[str, Any] = field(repr=False)


@dataclass
class Hello(ServerEvent):
    session: Optional[SessionSummary] = None
    protocol: int = 0


@dataclass
class StepResult(ServerEvent):
    result: Optional[StepResponse] = None
    agents: List[AgentState] = field(default_factory=list)


@dataclass
class Arrival(ServerEvent):
    agent: str = ""
    step: int = 0


def parse_event(m: Dict[str, Any]) -> ServerEvent:
    """The typed form of one ServerMessage (unknown types come back as ServerEvent)."""
    kind = m.get("type", "")
    if kind == "hello":
        return Hello(kind, m, SessionSummary.from_dict(m["session"]), int(m["protocol"]))
    if kind == "step_result":
        return StepResult(kind, m, StepResponse.from_dict(m["result"]),
                          [AgentState.from_dict(a) for a in m.get("agents", [])])
    if kind == "arrival":
        return Arrival(kind, m, m["agent"], int(m["step"]))
    return ServerEvent(kind, m)
