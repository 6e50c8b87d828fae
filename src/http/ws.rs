//! The session WebSocket (`GET /v1/sessions/{id}/ws`): controllers step over it, viewers
//! subscribe to events. Described in `api/asyncapi.yaml`.
//!
//! The socket is split into a receiving task (parses client messages, runs them) and a
//! sending task (forwards replies, session events and pings). Events come from the
//! session's bounded broadcast channel: a socket that cannot keep up loses the oldest
//! events, is told how many with `lagged`, and can `resync`; the session never waits for
//! it.

use super::auth::Caller;
use super::error::{decode, ApiError};
use super::state::AppState;
use crate::session::registry::Handle;
use crate::session::Event;
use axum::extract::ws::{CloseFrame, Message, Utf8Bytes, WebSocket, WebSocketUpgrade};
use axum::extract::{Path, State};
use axum::response::Response;
use chs_api as api;
use futures_util::{SinkExt, StreamExt};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio::sync::{broadcast, mpsc};

/// How often the server pings; a socket silent for three intervals is closed.
const PING_EVERY: Duration = Duration::from_secs(15);
/// A client that takes longer than this to accept one message is dropped.
const WRITE_TIMEOUT: Duration = Duration::from_secs(10);

/// The session WebSocket (upgrade). See `api/asyncapi.yaml` for the messages.
#[utoipa::path(get, path = "/v1/sessions/{id}/ws", tag = "control",
    params(("id" = String, Path, description = "Session id (UUID)")),
    responses(
        (status = 101, description = "Switching protocols: JSON messages tagged by `type` \
            (`ClientMessage` in, `ServerMessage` out), described in api/asyncapi.yaml"),
        (status = 400, description = "Not a WebSocket upgrade request", content_type = "application/problem+json", body = api::Problem),
        (status = 401, description = "No valid token", content_type = "application/problem+json", body = api::Problem),
        (status = 404, description = "No such session", content_type = "application/problem+json", body = api::Problem)))]
pub async fn upgrade(
    State(state): State<AppState>,
    c: Caller,
    Path(id): Path<String>,
    headers: axum::http::HeaderMap,
    ws: Result<WebSocketUpgrade, axum::extract::ws::rejection::WebSocketUpgradeRejection>,
) -> Result<Response, ApiError> {
    // Browsers send cookies and `?token=` with a cross-site handshake too: only pages of
    // this server's origin or of the allow-list may open a socket.
    let origin = headers.get(axum::http::header::ORIGIN);
    if !state.origin_allowed(origin, headers.get(axum::http::header::HOST)) {
        return Err(ApiError::Forbidden(format!(
            "origin {} may not open this WebSocket; start the server with --cors-origin for it",
            origin.and_then(|o| o.to_str().ok()).unwrap_or("?")
        )));
    }
    let h = state.session(&id, &c)?;
    let ws = ws.map_err(|e| ApiError::BadRequest {
        detail: format!("this route is a WebSocket: {}", e.body_text()),
        field: None,
    })?;
    let Ok(place) = state.websockets.clone().try_acquire_owned() else {
        return Err(ApiError::Unavailable(format!(
            "this server has {} WebSockets open, its limit (--max-websockets): close one, or \
             try again later",
            state.limits().max_websockets
        )));
    };
    let max = state.limits().max_body_bytes as usize;
    Ok(ws
        .max_message_size(max)
        .max_frame_size(max)
        .on_upgrade(move |socket| async move {
            run(socket, state, h).await;
            drop(place);
        }))
}

/// What the receiving task asks the sending task to do.
enum Out {
    Send(Arc<Event>),
    Subscribe(Option<u64>),
    Resync,
}

/// The event's JSON, made once and shared with every other socket that sends it.
fn text(m: &Event) -> Message {
    Message::Text(Utf8Bytes::try_from(m.json()).unwrap_or_else(|_| Utf8Bytes::from_static("{}")))
}

async fn run(socket: WebSocket, state: AppState, h: Arc<Handle>) {
    state.metrics.ws_connections.fetch_add(1, Ordering::Relaxed);
    let (mut sink, mut stream) = socket.split();
    let hello = state
        .read(h.clone(), |s| api::ServerMessage::Hello {
            session: s.summary(),
            protocol: api::PROTOCOL_VERSION,
        })
        .await;
    let ok = match hello {
        Ok(m) => sink.send(text(&Event::new(m))).await.is_ok(),
        Err(_) => false,
    };
    if !ok {
        state.metrics.ws_connections.fetch_sub(1, Ordering::Relaxed);
        return;
    }
    let (out_tx, out_rx) = mpsc::channel::<Out>(32);
    let subscribed = Arc::new(AtomicBool::new(false));
    let started = Instant::now();
    let last_heard = Arc::new(AtomicU64::new(0));
    let mut send_task = tokio::spawn(send_loop(
        sink,
        out_rx,
        state.clone(),
        h.clone(),
        subscribed.clone(),
        last_heard.clone(),
        started,
    ));
    let recv_state = state.clone();
    let mut recv_task = tokio::spawn(async move {
        while let Some(Ok(msg)) = stream.next().await {
            last_heard.store(started.elapsed().as_millis() as u64, Ordering::Relaxed);
            let m = match msg {
                Message::Text(t) => t,
                Message::Binary(_) => {
                    let e = ApiError::BadRequest {
                        detail: "send JSON text messages, not binary ones".into(),
                        field: None,
                    };
                    let _ = out_tx
                        .send(Out::Send(Event::new(api::ServerMessage::Error {
                            problem: e.problem(),
                        })))
                        .await;
                    continue;
                }
                Message::Close(_) => break,
                Message::Ping(_) | Message::Pong(_) => continue,
            };
            let reply = match decode::<api::ClientMessage>(m.as_bytes()) {
                Err(e) => Some(Out::Send(Event::new(api::ServerMessage::Error {
                    problem: e.problem(),
                }))),
                Ok(cm) => handle(&recv_state, &h, cm, subscribed.load(Ordering::Acquire)).await,
            };
            if let Some(r) = reply {
                if out_tx.send(r).await.is_err() {
                    break;
                }
            }
        }
    });
    tokio::select! {
        _ = &mut send_task => recv_task.abort(),
        _ = &mut recv_task => {
            // Let the sender flush what it holds, then stop it.
            let _ = tokio::time::timeout(Duration::from_millis(200), &mut send_task).await;
            send_task.abort();
        }
    }
    state.metrics.ws_connections.fetch_sub(1, Ordering::Relaxed);
}

fn error(e: ApiError) -> Option<Out> {
    Some(Out::Send(Event::new(api::ServerMessage::Error {
        problem: e.problem(),
    })))
}

/// Runs one client message; returns what to send back (subscribed sockets get step
/// results and clock changes as events instead).
async fn handle(
    state: &AppState,
    h: &Arc<Handle>,
    m: api::ClientMessage,
    subscribed: bool,
) -> Option<Out> {
    match m {
        api::ClientMessage::Step(req) => step(state, h, Some(req), subscribed).await,
        api::ClientMessage::Tick => step(state, h, None, subscribed).await,
        api::ClientMessage::Subscribe { since_seq } => Some(Out::Subscribe(since_seq)),
        api::ClientMessage::Resync => Some(Out::Resync),
        api::ClientMessage::Ping { nonce } => {
            Some(Out::Send(Event::new(api::ServerMessage::Pong { nonce })))
        }
        api::ClientMessage::Clock(c) => {
            match state.on_handle(h.clone(), move |h| h.set_clock(c)).await {
                Ok(c) if !subscribed => {
                    Some(Out::Send(Event::new(api::ServerMessage::ClockChanged {
                        running: c.running,
                        interval_ms: c.interval_ms.unwrap_or_default(),
                    })))
                }
                Ok(_) => None,
                Err(e) => error(e),
            }
        }
    }
}

async fn step(
    state: &AppState,
    h: &Arc<Handle>,
    req: Option<api::StepRequest>,
    subscribed: bool,
) -> Option<Out> {
    match state.step(h.clone(), req).await {
        // A subscribed socket gets the fresh result as an event.
        Ok((_, true)) if subscribed => None,
        Ok((r, _)) => {
            let seq = r.seq;
            let held = state
                .read(h.clone(), move |s| s.result_for(seq))
                .await
                .ok()
                .flatten();
            Some(Out::Send(held.unwrap_or_else(|| {
                Event::new(api::ServerMessage::StepResult {
                    result: (*r).clone(),
                    agents: Vec::new(),
                })
            })))
        }
        Err(e) => error(e),
    }
}

async fn next_event(
    rx: &mut Option<broadcast::Receiver<Arc<Event>>>,
) -> Result<Arc<Event>, broadcast::error::RecvError> {
    match rx {
        Some(rx) => rx.recv().await,
        None => std::future::pending().await,
    }
}

/// Returns once the node has let the session go (never, if its handle is dropped first).
async fn until_gone(gone: &mut tokio::sync::watch::Receiver<bool>) {
    loop {
        if *gone.borrow_and_update() {
            return;
        }
        if gone.changed().await.is_err() {
            return std::future::pending().await;
        }
    }
}

/// Sends a close frame, giving a client that does not read one second to take it.
async fn close(
    sink: &mut futures_util::stream::SplitSink<WebSocket, Message>,
    code: u16,
    reason: &'static str,
) {
    let frame = Message::Close(Some(CloseFrame {
        code,
        reason: Utf8Bytes::from_static(reason),
    }));
    let _ = tokio::time::timeout(Duration::from_secs(1), sink.send(frame)).await;
}

/// Writes one message unless the client stops reading (then the socket is given up) or
/// the server shuts down. Returns whether the socket is still usable.
async fn write(
    sink: &mut futures_util::stream::SplitSink<WebSocket, Message>,
    m: Message,
    closing: &mut tokio::sync::watch::Receiver<bool>,
) -> bool {
    if *closing.borrow() {
        return false;
    }
    tokio::select! {
        r = tokio::time::timeout(WRITE_TIMEOUT, sink.send(m)) => matches!(r, Ok(Ok(()))),
        _ = closing.changed() => false,
    }
}

/// The sending side of a socket: replies, session events, pings and shutdown, in one
/// `select!` loop.
///
/// About 80 lines because the loop is one `select!` over those four sources, and each arm
/// changes state the others read (the subscription, the sink, the shutdown watch): cut
/// into functions, every arm would take and hand back all of it.
async fn send_loop(
    mut sink: futures_util::stream::SplitSink<WebSocket, Message>,
    mut out: mpsc::Receiver<Out>,
    state: AppState,
    h: Arc<Handle>,
    subscribed: Arc<AtomicBool>,
    last_heard: Arc<AtomicU64>,
    started: Instant,
) {
    let mut events = None;
    let mut ping = tokio::time::interval(PING_EVERY);
    ping.tick().await;
    let mut closing = state.closing.subscribe();
    let mut gone = h.watch_gone();
    loop {
        let msg: Arc<Event> = tokio::select! {
            o = out.recv() => match o {
                None => break,
                Some(Out::Send(m)) => m,
                Some(Out::Subscribe(since)) => {
                    let r = state.read(h.clone(), move |s| s.subscribe_from(since)).await;
                    match r {
                        Ok((rx, backlog)) => {
                            events = Some(rx);
                            subscribed.store(true, Ordering::Release);
                            let mut failed = false;
                            for m in backlog {
                                if !write(&mut sink, text(&m), &mut closing).await {
                                    failed = true;
                                    break;
                                }
                            }
                            if failed { break; }
                            continue;
                        }
                        Err(e) => Event::new(api::ServerMessage::Error { problem: e.problem() }),
                    }
                }
                Some(Out::Resync) => {
                    match state.read(h.clone(), |s| s.snapshot_message()).await {
                        Ok(m) => Event::new(m),
                        Err(e) => Event::new(api::ServerMessage::Error { problem: e.problem() }),
                    }
                }
            },
            ev = next_event(&mut events) => match ev {
                Ok(m) => m,
                Err(broadcast::error::RecvError::Lagged(n)) => {
                    state.metrics.ws_lagged_events.fetch_add(n, Ordering::Relaxed);
                    Event::new(api::ServerMessage::Lagged { missed: n })
                }
                Err(broadcast::error::RecvError::Closed) => Event::new(api::ServerMessage::SessionClosed),
            },
            _ = ping.tick() => {
                let heard = last_heard.load(Ordering::Relaxed);
                let silent = started.elapsed().as_millis() as u64 - heard;
                if silent > 3 * PING_EVERY.as_millis() as u64 {
                    close(&mut sink, 1001, "no pong: closing an idle socket").await;
                    break;
                }
                if !write(&mut sink, Message::Ping(Default::default()), &mut closing).await {
                    break;
                }
                continue;
            }
            _ = closing.changed() => {
                close(&mut sink, 1001, "server shutting down").await;
                break;
            }
            _ = until_gone(&mut gone) => {
                // 1012: the client should connect again; the node that holds the session
                // then serves it (or this one, once it takes it back).
                close(&mut sink, 1012, "this node no longer holds the session: connect again").await;
                break;
            }
        };
        if !write(&mut sink, text(&msg), &mut closing).await {
            if *closing.borrow() {
                close(&mut sink, 1001, "server shutting down").await;
            }
            break;
        }
        if matches!(msg.message(), api::ServerMessage::SessionClosed) {
            close(&mut sink, 1000, "session deleted").await;
            break;
        }
    }
}
