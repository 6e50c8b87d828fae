asyncapi: 3.0.0
info:
  title: chs session WebSocket
  version: "1"
  description: |
    One WebSocket per session at `GET /v1/sessions/{id}/ws` (the handshake is in
    `openapi/openapi.json`). Text frames carry one JSON object each, tagged by `type`;
    the payload schemas are the `ClientMessage` and `ServerMessage` components of the
    OpenAPI document (generated from the `chs-api` crate, so both documents describe the
    same types).

    - On connect the server sends `hello` (the session summary, protocol version 1).
    - A controller sends `step` (the body of `POST /v1/sessions/{id}/step` plus
      `"type": "step"`) and gets `step_result`, or `error` with a problem document naming
      the field and agent. Idempotency is the same as over REST: the same `seq` returns the
      same result; an older one is an `error` with status 409.
    - A viewer sends `subscribe`; it then gets a `snapshot` (state and map) and every event
      of the session: `step_result` (with every agent after the step), `map_delta`,
      `arrival`, `mode_switch`, `fleet_changed`, `clock_changed`, `session_closed`.
      A subscribed controller gets its own step results as events, once.
    - Reconnect: `subscribe` with `since_seq` (the last `seq` seen) replays the step results
      after it while the server still holds them (the last 64), or sends a snapshot.
    - Slow consumers: each socket has a bounded buffer (`ws_buffer` of `GET /v1/limits`,
      256 by default; fewer for large fleets, so that a session buffers about 64 MiB of
      step results at most). A socket that falls behind loses the oldest events and
      receives `lagged` with the number missed; it should send `resync` for a fresh
      snapshot. The session never waits for a socket.
    - Bounds and moves: a server holds at most `max_websockets` sockets (`GET
      /v1/limits`); one more is refused with 503 at the handshake. In a cluster, a node
      that lets a session go (its lease lapsed, or another node took it) closes its
      sockets with code 1012: connect again (through the proxy, or to the node a REST
      request redirects to) and `subscribe` with `since_seq` to resume.
    - Keep-alive: the server pings every 15 s and closes a socket silent for 45 s; clients
      may also send `ping` (answered by `pong` with the same `nonce`).
    - Physical robots (external sessions): under the session's `config.execution`
      (`simultaneous` by default: all robots move at once and any may fail to move), an
      action whose move enters a cell a robot stands on at the start of the step lists that
      robot in `after`: carry it out only once that robot has left. A report may carry a
      new `goal` (the next task, one round trip a step) and `hold: true` (the robot stands
      still this step; nobody is sent into its cell). An arrived robot under `finish` stays
      an obstacle on its cell until it is removed or given a new goal.
    - Robots that turn (`config.motion: rotate`): every agent has a `heading` (`N`, `E`,
      `S`, `W`) in its spec, its reports and its state; a step result's action is
      `forward`, `turn_cw`, `turn_ccw` or `wait` (LoRR's indices 0 to 3 in `action`), with
      the `heading` it leaves the robot in. `forward` drives one cell the way the robot
      faces; a turn keeps it in its cell.
    - Labels: a step result's action has `mode` `planner`, `policy`, `inheritance` or
      `fallback` (who chose the executed action; `inheritance` where the conflict
      resolution overrode the agent's own proposal, and then `shielded` is true;
      `fallback`, with `reason` `stall`, where the never-stuck fallback's search drives a
      stalled group); agent states and `mode_switch` carry `planner`, `policy` or
      `fallback`, the mode the agent's `reason` puts it in.
    - Simulated sessions: `tick` steps once, `clock` runs or pauses (as `PUT .../clock`).
    - Authentication (when the server has tokens): `Authorization: Bearer` on the
      handshake, or `?token=` for browsers.
servers:
  local:
    host: localhost:8080
    protocol: ws
channels:
  session:
    address: /v1/sessions/{id}/ws
    parameters:
      id:
        description: The session id (UUID v4).
    messages:
      client:
        name: ClientMessage
        contentType: application/json
        payload:
          $ref: "../openapi/openapi.json#/components/schemas/ClientMessage"
        examples:
          - name: subscribe
            payload: { "type": "subscribe" }
          - name: step
            payload:
              type: step
              seq: 12
              agents:
                - id: r1
                  position: { row: 3, col: 4 }
                  window: ["#..", "...", "..."]
                - id: r2
                  position: { row: 3, col: 5 }
                  goal: { row: 9, col: 1 }
                - id: r3
                  position: { row: 0, col: 0 }
                  hold: true
          - name: ping
            payload: { "type": "ping", "nonce": 7 }
      server:
        name: ServerMessage
        contentType: application/json
        payload:
          $ref: "../openapi/openapi.json#/components/schemas/ServerMessage"
        examples:
          - name: lagged
            payload: { "type": "lagged", "missed": 17 }
          - name: arrival
            payload: { "type": "arrival", "agent": "r1", "step": 42 }
operations:
  sendToSession:
    action: send
    channel:
      $ref: "#/channels/session"
    messages:
      - $ref: "#/channels/session/messages/client"
  receiveFromSession:
    action: receive
    channel:
      $ref: "#/channels/session"
    messages:
      - $ref: "#/channels/session/messages/server"
