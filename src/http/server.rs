//! Serving: the accept loop (hyper with a header-read timeout), the graceful shutdown
//! that drains in-flight requests, the signals that start it, and the demo session of
//! `chs serve --demo`.
//!
//! Exists apart from the router because it owns sockets and time, which the router's tests
//! do without.

use super::router::router;
use super::state::AppState;
use chs_api as api;
use std::sync::atomic::Ordering;
use std::time::Duration;

/// How long shutdown waits for in-flight requests before it gives up on them.
pub const SHUTDOWN_GRACE: Duration = Duration::from_secs(25);

/// Serves the application on `listener` until `shutdown` resolves; then stops accepting,
/// turns `/readyz` to 503, closes the WebSockets, lets in-flight requests (and the steps
/// they run) finish, and returns.
///
/// Our own accept loop rather than `axum::serve`: hyper's header-read timeout needs a timer,
/// and without it a client that sends its headers slowly holds a connection forever.
pub async fn serve(
    listener: tokio::net::TcpListener,
    state: AppState,
    shutdown: impl std::future::Future<Output = ()> + Send + 'static,
) -> std::io::Result<()> {
    use hyper_util::rt::{TokioExecutor, TokioIo, TokioTimer};
    use hyper_util::server::conn::auto::Builder;
    use tower::ServiceExt;
    let header_timeout = Duration::from_millis(state.limits().header_timeout_ms);
    let draining = state.draining.clone();
    let closing = state.closing.clone();
    let app = router(state);
    let graceful = hyper_util::server::graceful::GracefulShutdown::new();
    let mut shutdown = std::pin::pin!(shutdown);
    loop {
        let (stream, _peer) = tokio::select! {
            accepted = listener.accept() => match accepted {
                Ok(c) => c,
                Err(e) => {
                    // Out of file descriptors and the like: back off, keep serving.
                    tracing::warn!(error = %e, "accept failed");
                    tokio::time::sleep(Duration::from_millis(50)).await;
                    continue;
                }
            },
            _ = &mut shutdown => break,
        };
        let _ = stream.set_nodelay(true);
        let svc = app
            .clone()
            .map_request(|req: axum::http::Request<hyper::body::Incoming>| {
                req.map(axum::body::Body::new)
            });
        let svc = hyper_util::service::TowerToHyperService::new(svc);
        let mut builder = Builder::new(TokioExecutor::new());
        builder
            .http1()
            .timer(TokioTimer::new())
            .header_read_timeout(header_timeout);
        builder
            .http2()
            .timer(TokioTimer::new())
            .enable_connect_protocol();
        let conn = builder
            .serve_connection_with_upgrades(TokioIo::new(stream), svc)
            .into_owned();
        let conn = graceful.watch(conn);
        tokio::spawn(async move {
            if let Err(e) = conn.await {
                tracing::debug!(error = %e, "connection ended with an error");
            }
        });
    }
    drop(listener);
    draining.store(true, Ordering::Release);
    closing.send_replace(true);
    tracing::info!("shutting down: finishing in-flight requests");
    tokio::select! {
        _ = graceful.shutdown() => {}
        _ = tokio::time::sleep(SHUTDOWN_GRACE) => {
            tracing::warn!("shutdown grace period over; dropping the connections left");
        }
    }
    Ok(())
}

/// Resolves on SIGINT or SIGTERM.
pub async fn shutdown_signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! {
        _ = ctrl_c => {}
        _ = term => {}
    }
}

/// The demo session of `chs serve --demo`: a 32 x 32 random floor (20 % obstacles), 32
/// robots exploring it, lifelong (a new goal at each arrival), five steps a second.
pub fn demo_session() -> api::CreateSession {
    api::CreateSession {
        name: Some("demo: 32 robots exploring a 32 x 32 floor".into()),
        world: api::World::Simulated,
        map: api::MapSource::Generate(api::GeneratorSpec {
            generator: api::Generator::Random,
            width: 32,
            height: 32,
            density: 0.2,
            seed: 7,
        }),
        agents: Vec::new(),
        random_agents: Some(api::RandomFleet { count: 32, seed: 7 }),
        config: api::SessionConfig {
            on_target: api::OnTarget::Restart,
            step_interval_ms: Some(200),
            max_steps: Some(0),
            ..Default::default()
        },
    }
}
