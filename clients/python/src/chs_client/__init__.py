"""chs-client: the Python client of the chs planning service.

It exists so that Python controllers and researchers reach chs without hand-written
HTTP: `Client` for sessions and steps (REST, typed answers, `ChsError` with the server's
problem document, idempotent retries), `Client.stream` for the session WebSocket,
`LocalServer` to start a `chs serve` for a test or notebook, and `chs_client.pogema` to
play POGEMA episodes through the service (imported on demand: it needs `pogema`).
"""

from .client import ChsConnectionError, ChsError, Client, Session
from .server import LocalServer
from .types import (ACTIONS, AHEAD, COMMANDS, HEADINGS, MOVES, AgentAction, AgentReport, AgentSpec, AgentState,
                    Arrival, CellUpdate, ChangeAck, Hello, Pos, ServerEvent, SessionState,
                    SessionSummary, StepResponse, StepResult, parse_event, turned)

__version__ = "0.1.0"

__all__ = [
    "Client", "Session", "ChsError", "ChsConnectionError", "LocalServer",
    "ACTIONS", "MOVES", "COMMANDS", "HEADINGS", "AHEAD", "turned", "Pos", "AgentSpec", "AgentReport", "AgentAction", "AgentState",
    "CellUpdate", "ChangeAck", "StepResponse", "SessionSummary", "SessionState",
    "ServerEvent", "Hello", "StepResult", "Arrival", "parse_event",
]
