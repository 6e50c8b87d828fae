"""The REST client of the chs planning service, on the standard library's urllib.

It exists so that a Python controller (a warehouse bridge, a benchmark harness, the POGEMA
adapter in `chs_client.pogema`) drives sessions with typed answers and one error type,
`ChsError`, carrying the problem+json document the server sends (status, title, detail,
and the offending `field` and `agent`). A step is idempotent by its `seq`: `step(...,
retries=N)` resends the very same body after a connection error or a 503, and the server
answers a repeated seq without stepping twice. Session creation retries likewise under an
`Idempotency-Key`.
"""

from __future__ import annotations

import http.client
import json
import socket
import time
import urllib.error
import urllib.parse
import urllib.request
import uuid
from typing import Any, Dict, Iterable, Iterator, List, Optional, Sequence, Union

from .types import (AgentReport, AgentSpec, CellUpdate, ChangeAck, Pos, PosLike,
                    ServerEvent, SessionState, SessionSummary, StepResponse)

ReportLike = Union[AgentReport, Dict[str, Any]]
SpecLike = Union[AgentSpec, Dict[str, Any]]

#: Statuses worth resending an idempotent request for: the server was overloaded or the
#: request timed out on its side, nothing was applied twice.
RETRY_STATUSES = (502, 503, 504)


class ChsError(Exception):
    """The service refused a request (its problem+json document), or could not be reached.

    `status` is the HTTP status (None when the server could not be reached at all);
    `title`, `detail`, `field` (a JSON path such as `agents[0].position`) and `agent`
    come from the problem document; `problem` is the whole document.
    """

    def __init__(self, status: Optional[int], title: str, detail: str = "",
                 field: Optional[str] = None, agent: Optional[str] = None,
                 problem: Optional[Dict[str, Any]] = None, method: str = "", path: str = ""):
        self.status = status
        self.title = title
        self.detail = detail
        self.field = field
        self.agent = agent
        self.problem = problem or {}
        self.method = method
        self.path = path
        where = f"{method} {path}: " if method else ""
        code = f"{status} " if status is not None else ""
        extra = "".join(f", {k} {v}" for k, v in (("field", field), ("agent", agent)) if v)
        super().__init__(f"{where}{code}{title}{': ' + detail if detail else ''}{extra}")


class ChsConnectionError(ChsError):
    """The server could not be reached or the connection broke before an answer came."""


def _reports(agents: Iterable[ReportLike]) -> List[Dict[str, Any]]:
    return [a.to_dict() if isinstance(a, AgentReport) else dict(a) for a in agents]


def _specs(agents: Iterable[SpecLike]) -> List[Dict[str, Any]]:
    return [a.to_dict() if isinstance(a, AgentSpec) else dict(a) for a in agents]


class Client:
    """A chs server at `base_url` (`http://127.0.0.1:8080`), optionally with a bearer token.

    Every request has a timeout (`timeout` seconds). Methods return the typed wire types of
    `chs_client.types`, or plain dicts for open-ended documents (metrics, map).
    """

    def __init__(self, base_url: str, token: Optional[str] = None, timeout: float = 30.0):
        if not base_url.startswith(("http://", "https://")):
            raise ValueError(f"base_url must start with http:// or https://, got {base_url!r}")
        self.base_url = base_url.rstrip("/")
        self.token = token
        self.timeout = timeout

    # --- transport -------------------------------------------------------------------

    def _headers(self, extra: Optional[Dict[str, str]] = None) -> Dict[str, str]:
        h = {"accept": "application/json, application/problem+json"}
        if self.token:
            h["authorization"] = f"Bearer {self.token}"
        h.update(extra or {})
        return h

    def request(self, method: str, path: str, body: Any = None,
                headers: Optional[Dict[str, str]] = None, retries: int = 0,
                backoff: float = 0.05) -> Any:
        """One request; the parsed JSON answer. Raises ChsError for an error status and
        ChsConnectionError when no answer came. With `retries`, only safe for idempotent
        requests, resends the same bytes after a connection error or a 502/503/504."""
        data = json.dumps(body).encode() if body is not None else None
        hdrs = self._headers(headers)
        if data is not None:
            hdrs["content-type"] = "application/json"
        attempt = 0
        while True:
            try:
                return self._once(method, path, data, hdrs)
            except ChsError as e:
                retryable = isinstance(e, ChsConnectionError) or e.status in RETRY_STATUSES
                if not retryable or attempt >= retries:
                    raise
            attempt += 1
            time.sleep(backoff * (2 ** (attempt - 1)))

    def _once(self, method: str, path: str, data: Optional[bytes],
              hdrs: Dict[str, str]) -> Any:
        req = urllib.request.Request(self.base_url + path, data=data, headers=hdrs,
                                     method=method)
        try:
            with urllib.request.urlopen(req, timeout=self.timeout) as r:
                raw = r.read()
                return json.loads(raw) if raw else None
        except urllib.error.HTTPError as e:
            raw = e.read()
            try:
                doc = json.loads(raw)
            except ValueError:
                doc = None
            if isinstance(doc, dict) and "title" in doc:
                raise ChsError(doc.get("status", e.code), doc.get("title", ""),
                               doc.get("detail", ""), doc.get("field"), doc.get("agent"),
                               doc, method, path) from None
            text = raw.decode(errors="replace")[:500]
            raise ChsError(e.code, e.reason or "error", text, method=method,
                           path=path) from None
        except (urllib.error.URLError, ConnectionError, socket.timeout,
                http.client.HTTPException, OSError) as e:
            reason = getattr(e, "reason", e)
            raise ChsConnectionError(None, "connection failed",
                                     f"{self.base_url}: {reason}", method=method,
                                     path=path) from e

    # --- sessions ----------------------------------------------------------------------

    def create_session(self, map: Union[Dict[str, Any], Sequence[str]],
                       agents: Iterable[SpecLike] = (), config: Optional[Dict[str, Any]] = None,
                       name: Optional[str] = None, world: Optional[str] = None,
                       random_agents: Optional[Dict[str, Any]] = None,
                       idempotency_key: Optional[str] = None,
                       retries: int = 0) -> SessionState:
        """`POST /v1/sessions`. `map` is a MapSource dict or a list of rows ('.' free, '#'
        blocked). With `retries`, an `Idempotency-Key` is sent (a new one unless given),
        so that a retried create never makes a second session."""
        if not isinstance(map, dict):
            map = {"kind": "rows", "rows": list(map)}
        body: Dict[str, Any] = {"map": map}
        specs = _specs(agents)
        if specs:
            body["agents"] = specs
        for k, v in (("config", config), ("name", name), ("world", world),
                     ("random_agents", random_agents)):
            if v is not None:
                body[k] = v
        headers = {}
        if idempotency_key is None and retries:
            idempotency_key = str(uuid.uuid4())
        if idempotency_key is not None:
            headers["Idempotency-Key"] = idempotency_key
        return SessionState.from_dict(
            self.request("POST", "/v1/sessions", body, headers, retries=retries))

    def list_sessions(self) -> List[SessionSummary]:
        """`GET /v1/sessions`."""
        d = self.request("GET", "/v1/sessions")
        return [SessionSummary.from_dict(s) for s in d["sessions"]]

    def get_session(self, session_id: str) -> SessionState:
        """`GET /v1/sessions/{id}`: summary, config and every robot."""
        return SessionState.from_dict(self.request("GET", f"/v1/sessions/{_q(session_id)}"))

    def delete_session(self, session_id: str) -> None:
        """`DELETE /v1/sessions/{id}`."""
        self.request("DELETE", f"/v1/sessions/{_q(session_id)}")

    def step(self, session_id: str, seq: int, agents: Iterable[ReportLike] = (),
             cells: Iterable[Union[CellUpdate, Dict[str, Any]]] = (), retries: int = 0,
             backoff: float = 0.05) -> StepResponse:
        """`POST /v1/sessions/{id}/step` with a strictly increasing `seq`. With `retries`,
        the same body is resent after a connection error: the server answers a repeated
        seq with the answer it gave, without stepping twice."""
        body: Dict[str, Any] = {"seq": int(seq), "agents": _reports(agents)}
        cs = [c.to_dict() if isinstance(c, CellUpdate) else dict(c) for c in cells]
        if cs:
            body["cells"] = cs
        return StepResponse.from_dict(self.request(
            "POST", f"/v1/sessions/{_q(session_id)}/step", body, retries=retries,
            backoff=backoff))

    # --- fleet and map -----------------------------------------------------------------

    def add_agents(self, session_id: str, agents: Iterable[SpecLike]) -> ChangeAck:
        """`POST /v1/sessions/{id}/agents`."""
        return ChangeAck.from_dict(self.request(
            "POST", f"/v1/sessions/{_q(session_id)}/agents", {"agents": _specs(agents)}))

    def remove_agent(self, session_id: str, agent: str) -> ChangeAck:
        """`DELETE /v1/sessions/{id}/agents/{agent}` (how a POGEMA client models an agent
        that vanishes on its goal)."""
        return ChangeAck.from_dict(self.request(
            "DELETE", f"/v1/sessions/{_q(session_id)}/agents/{_q(agent)}"))

    def set_goal(self, session_id: str, agent: str, goal: PosLike) -> ChangeAck:
        """`PUT /v1/sessions/{id}/agents/{agent}/goal`, between steps. Within a step, put
        the goal in the robot's report instead (one round trip)."""
        return ChangeAck.from_dict(self.request(
            "PUT", f"/v1/sessions/{_q(session_id)}/agents/{_q(agent)}/goal",
            {"goal": Pos.of(goal).to_dict()}))

    def report_cells(self, session_id: str,
                     cells: Iterable[Union[CellUpdate, Dict[str, Any]]]) -> ChangeAck:
        """`POST /v1/sessions/{id}/cells`: cells found blocked or freed outside a step."""
        cs = [c.to_dict() if isinstance(c, CellUpdate) else dict(c) for c in cells]
        return ChangeAck.from_dict(self.request(
            "POST", f"/v1/sessions/{_q(session_id)}/cells", {"cells": cs}))

    def map(self, session_id: str, since: Optional[int] = None) -> Dict[str, Any]:
        """`GET /v1/sessions/{id}/map` (a snapshot, or deltas after version `since`)."""
        q = f"?since={int(since)}" if since is not None else ""
        return self.request("GET", f"/v1/sessions/{_q(session_id)}/map{q}")

    def metrics(self, session_id: str) -> Dict[str, Any]:
        """`GET /v1/sessions/{id}/metrics`: steps, arrivals, decisions by mode and reason,
        shield interventions, map traffic, planning time."""
        return self.request("GET", f"/v1/sessions/{_q(session_id)}/metrics")

    def limits(self) -> Dict[str, Any]:
        """`GET /v1/limits`."""
        return self.request("GET", "/v1/limits")

    def health(self) -> Dict[str, Any]:
        """`GET /healthz`."""
        return self.request("GET", "/healthz")

    # --- WebSocket -------------------------------------------------------------------

    def stream(self, session_id: str, since_seq: Optional[int] = None, typed: bool = False,
               timeout: Optional[float] = None,
               resync_on_lag: bool = True) -> Iterator[Union[Dict[str, Any], ServerEvent]]:
        """Subscribe to a session's WebSocket and yield every ServerMessage (dicts, or the
        typed events of `chs_client.types` with `typed=True`): `hello` first, then the
        snapshot (or the replayed step results after `since_seq`), then every event. See
        `chs_client.stream.stream`."""
        from .stream import stream
        return stream(self, session_id, since_seq=since_seq, typed=typed,
                      timeout=self.timeout if timeout is None else timeout,
                      resync_on_lag=resync_on_lag)

    def session(self, session_id: str, seq: int = 0) -> "Session":
        """A handle on one session that numbers its steps itself, starting after `seq`."""
        return Session(self, session_id, seq)


class Session:
    """One session with the next `seq` kept for the caller: `s.step(reports)` sends seq+1,
    retried on connection errors (the same seq, so never applied twice)."""

    def __init__(self, client: Client, session_id: str, seq: int = 0, retries: int = 3):
        self.client = client
        self.id = session_id
        self.seq = seq
        self.retries = retries

    def step(self, agents: Iterable[ReportLike] = (),
             cells: Iterable[Union[CellUpdate, Dict[str, Any]]] = ()) -> StepResponse:
        r = self.client.step(self.id, self.seq + 1, agents, cells, retries=self.retries)
        self.seq = r.seq
        return r

    def __getattr__(self, name: str) -> Any:
        # get_session, metrics, remove_agent, ... with this session's id filled in.
        fn = getattr(self.client, name)
        return lambda *a, **k: fn(self.id, *a, **k)


def _q(s: str) -> str:
    return urllib.parse.quote(str(s), safe="")
