"""The session WebSocket (`GET /v1/sessions/{id}/ws`, described in `api/asyncapi.yaml`).

It exists so that a Python viewer or controller can follow a session live, as the
browser viewer does: `stream()` subscribes and yields every ServerMessage (`hello`,
`snapshot`, `step_result`, `map_delta`, `arrival`, `mode_switch`, `fleet_changed`, ...),
answering `lagged` with `resync` by itself. `SessionSocket` is the socket underneath, for
a controller that also steps over it (`step`, answered by `step_result` or `error`).
Uses `websocket-client`; the bearer token goes in the handshake's Authorization header.
"""

from __future__ import annotations

import json
from typing import TYPE_CHECKING, Any, Dict, Iterable, Iterator, Optional, Union

from .types import AgentReport, ServerEvent, StepResponse, parse_event

if TYPE_CHECKING:  # pragma: no cover
    from .client import Client


def _ws_url(base_url: str, session_id: str) -> str:
    if base_url.startswith("https://"):
        root = "wss://" + base_url[len("https://"):]
    else:
        root = "ws://" + base_url[len("http://"):]
    return f"{root}/v1/sessions/{session_id}/ws"


class SessionSocket:
    """One WebSocket on a session. `recv()` returns the next ServerMessage as a dict;
    `hello` (the first message) is read on connect and kept in `self.hello`."""

    def __init__(self, client: "Client", session_id: str, timeout: Optional[float] = 30.0):
        try:
            import websocket  # websocket-client
        except ImportError as e:  # pragma: no cover
            raise ImportError("chs_client.stream needs websocket-client: "
                              "pip install websocket-client") from e
        from .client import ChsConnectionError, ChsError
        self._errors = (ChsError, ChsConnectionError)
        self._websocket = websocket
        self.url = _ws_url(client.base_url, session_id)
        headers = [f"Authorization: Bearer {client.token}"] if client.token else []
        try:
            self.ws = websocket.create_connection(self.url, timeout=timeout, header=headers)
        except websocket.WebSocketBadStatusException as e:
            raise ChsError(e.status_code, "WebSocket handshake refused", str(e),
                           method="GET", path=self.url) from None
        except (OSError, websocket.WebSocketException) as e:
            raise ChsConnectionError(None, "WebSocket connection failed",
                                     f"{self.url}: {e}", method="GET", path=self.url) from e
        self.hello = self.recv()
        if self.hello.get("type") != "hello":
            self.close()
            raise ChsError(None, "unexpected first message",
                           f"expected hello, got {self.hello.get('type')!r}", path=self.url)

    def send(self, message: Dict[str, Any]) -> None:
        self.ws.send(json.dumps(message))

    def recv(self) -> Dict[str, Any]:
        """The next message. Raises ChsConnectionError on a timeout or a closed socket."""
        ws = self._websocket
        _, conn_error = self._errors
        try:
            text = self.ws.recv()
        except ws.WebSocketTimeoutException:
            raise conn_error(None, "WebSocket timeout",
                             f"no message within {self.ws.gettimeout()} s", path=self.url) \
                from None
        except (OSError, ws.WebSocketException) as e:
            raise conn_error(None, "WebSocket closed", str(e), path=self.url) from e
        if not text:
            raise conn_error(None, "WebSocket closed", "the server closed the socket",
                             path=self.url)
        return json.loads(text)

    def subscribe(self, since_seq: Optional[int] = None) -> None:
        m: Dict[str, Any] = {"type": "subscribe"}
        if since_seq is not None:
            m["since_seq"] = int(since_seq)
        self.send(m)

    def step(self, seq: int, agents: Iterable[Union[AgentReport, Dict[str, Any]]] = ()
             ) -> StepResponse:
        """A step over the socket; waits for its `step_result` (other events in between
        are skipped) and raises ChsError for an `error` answer."""
        from .client import _reports
        error, _ = self._errors
        self.send({"type": "step", "seq": int(seq), "agents": _reports(agents)})
        while True:
            m = self.recv()
            if m.get("type") == "error":
                p = m.get("problem", {})
                raise error(p.get("status"), p.get("title", ""), p.get("detail", ""),
                            p.get("field"), p.get("agent"), p, "WS", self.url)
            if m.get("type") == "step_result" and m["result"]["seq"] == int(seq):
                return StepResponse.from_dict(m["result"])

    def close(self) -> None:
        try:
            self.ws.close()
        except Exception:  # closing a broken socket is not an error worth raising
            pass

    def __enter__(self) -> "SessionSocket":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def stream(client: "Client", session_id: str, since_seq: Optional[int] = None,
           typed: bool = False, timeout: Optional[float] = 30.0,
           resync_on_lag: bool = True) -> Iterator[Union[Dict[str, Any], ServerEvent]]:
    """Yield every message of a session's WebSocket: `hello`, then (after `subscribe`) a
    `snapshot` or the step results after `since_seq`, then each event as it happens.
    A `lagged` message is yielded and answered with `resync` (a fresh snapshot follows)
    unless `resync_on_lag` is False. `timeout` bounds the wait for each message (None:
    wait for ever; the server pings every 15 s). Closing the generator closes the socket.
    """
    sock = SessionSocket(client, session_id, timeout=timeout)
    try:
        yield parse_event(sock.hello) if typed else sock.hello
        sock.subscribe(since_seq)
        while True:
            m = sock.recv()
            yield parse_event(m) if typed else m
            if m.get("type") == "lagged" and resync_on_lag:
                sock.send({"type": "resync"})
            if m.get("type") == "session_closed":
                return
    finally:
        sock.close()
