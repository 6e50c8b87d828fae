//! `chs serve`: the service's flags and environment variables (`ServeArgs`), checked once
//! into a `ServeConfig` (the log filter parsed, the limits built and checked, the tokens
//! checked, ephemeral, a data directory or a PostgreSQL URL), and the wiring of a server from it: logging,
//! the model, the registry (opened and recovered by `Registry::open`), the listener, the
//! optional demo session.

use chs::session::registry::Registry;
use chs::session::store::{Node, StoreAt};
use chs_api::limits::Limits;
use clap::Args;
use std::path::PathBuf;
use std::sync::Arc;
use tracing_subscriber::EnvFilter;

/// `chs serve`. Every flag can also be set by the environment variable named beside it.
#[derive(Args)]
pub struct ServeArgs {
    /// Address to listen on.
    #[arg(long, env = "CHS_BIND", default_value = "127.0.0.1")]
    bind: String,
    /// Port (0: any free port; the one chosen is printed).
    #[arg(long, env = "CHS_PORT", default_value_t = 8080)]
    port: u16,
    /// The learned policy. The server refuses to start without a loadable model.
    #[arg(long, env = "CHS_MODEL", default_value = chs::learned::onnx::SHIPPED_MODEL)]
    model: PathBuf,
    /// ONNX Runtime intra-op threads per inference (sessions already run in parallel).
    #[arg(long, env = "CHS_ORT_THREADS", default_value_t = 1)]
    ort_threads: usize,
    /// Inferences that can run at once: ONNX Runtime sessions in the model's pool (0: one
    /// per core). Fleets stepping on different cores then infer in parallel.
    #[arg(long, env = "CHS_INFERENCE_SESSIONS", default_value_t = 0)]
    inference_sessions: usize,
    /// Session operations (steps, changes, reads) run at once; the others queue in arrival
    /// order (0: four per core).
    #[arg(long, env = "CHS_WORKERS", default_value_t = 0)]
    workers: usize,
    /// Create a simulated demo session at start (lifelong, stepping by itself), unless one
    /// was recovered from the data directory.
    #[arg(long, env = "CHS_DEMO")]
    demo: bool,
    /// Where sessions are stored (an embedded redb database, `chs.redb`); every accepted
    /// change is committed there before it is acknowledged, and recovered at start.
    #[arg(long, env = "CHS_DATA_DIR", default_value = "data")]
    data_dir: PathBuf,
    /// Store sessions in PostgreSQL instead of the data directory
    /// (`postgres://user:password@host:5432/db`): the same promise (committed before it
    /// is acknowledged), one database for several nodes. The schema is migrated at start.
    #[arg(long, env = "CHS_STORE", hide_env_values = true)]
    store: Option<String>,
    /// This node's name in the store's leases (with --store): stable across restarts, so
    /// that a node coming back takes back at once the sessions nobody took over. Default:
    /// the host name.
    #[arg(long, env = "CHS_NODE_ID")]
    node_id: Option<String>,
    /// Where clients reach this node (`http://10.0.0.5:8080`), with --store shared by
    /// several nodes: a request for a session this node holds, sent to another node, is
    /// redirected (307) here. Without it, such requests are answered 503.
    #[arg(long, env = "CHS_ADVERTISE")]
    advertise: Option<String>,
    /// How long a node's leases last after its last renewal (with --store): another node
    /// takes over the sessions of a node silent this long.
    #[arg(long, env = "CHS_LEASE_TTL_MS", default_value_t = chs::session::store::LEASE_TTL.as_millis() as u64)]
    lease_ttl_ms: u64,
    /// How often a node renews its leases (at most a third of --lease-ttl-ms).
    #[arg(long, env = "CHS_RENEW_MS", default_value_t = chs::session::store::RENEW_EVERY.as_millis() as u64)]
    renew_ms: u64,
    /// Keep sessions in memory only (nothing survives a restart).
    #[arg(long, env = "CHS_EPHEMERAL")]
    ephemeral: bool,
    /// Start even when some stored sessions cannot be recovered (they are reported and
    /// left in the store untouched); without it such a store stops the start-up.
    #[arg(long, env = "CHS_SKIP_BROKEN")]
    skip_broken: bool,
    /// Accepted bearer tokens, comma separated (none: authentication off). Never logged.
    #[arg(
        long = "token",
        env = "CHS_TOKENS",
        value_delimiter = ',',
        hide_env_values = true
    )]
    tokens: Vec<String>,
    /// Origins whose pages may call the API and open its WebSocket, comma separated
    /// (`https://ops.example.com`; none: same-origin pages only).
    #[arg(long = "cors-origin", env = "CHS_CORS_ORIGINS", value_delimiter = ',')]
    cors_origins: Vec<String>,
    /// Log filter (`info`, `debug`, `chs=debug,tower_http=info`, ...).
    #[arg(long, env = "CHS_LOG", default_value = "info")]
    log_level: String,
    /// Log lines as JSON objects instead of text.
    #[arg(long, env = "CHS_LOG_JSON")]
    log_json: bool,
    /// Request bodies larger than this are refused with 413.
    #[arg(long, env = "CHS_MAX_BODY_BYTES", default_value_t = Limits::default().max_body_bytes)]
    max_body_bytes: u64,
    /// Cells per map (width x height); a bigger map is refused.
    #[arg(long, env = "CHS_MAX_CELLS", default_value_t = Limits::default().max_cells)]
    max_cells: u64,
    /// Agents per session.
    #[arg(long, env = "CHS_MAX_AGENTS", default_value_t = Limits::default().max_agents)]
    max_agents: u64,
    /// Agents times cells per session: bounds the robots' knowledge (2 bits a cell each).
    #[arg(long, env = "CHS_MAX_AGENT_CELLS", default_value_t = Limits::default().max_agent_cells)]
    max_agent_cells: u64,
    /// Sessions per server; a create beyond it is refused with 429.
    #[arg(long, env = "CHS_MAX_SESSIONS", default_value_t = Limits::default().max_sessions)]
    max_sessions: u64,
    /// Requests handled at once; more wait.
    #[arg(long, env = "CHS_MAX_CONCURRENCY", default_value_t = Limits::default().max_concurrency)]
    max_concurrency: u64,
    /// A request taking longer is answered 503.
    #[arg(long, env = "CHS_REQUEST_TIMEOUT_MS", default_value_t = Limits::default().request_timeout_ms)]
    request_timeout_ms: u64,
    /// Events buffered per WebSocket viewer before it is told it lagged.
    #[arg(long, env = "CHS_WS_BUFFER", default_value_t = Limits::default().ws_buffer)]
    ws_buffer: u64,
    /// WebSockets open at once; one more is answered 503.
    #[arg(long, env = "CHS_MAX_WEBSOCKETS", default_value_t = Limits::default().max_websockets)]
    max_websockets: u64,
    /// A client that sends no headers within this is disconnected; one that sends no
    /// body within this is answered 408.
    #[arg(long, env = "CHS_HEADER_TIMEOUT_MS", default_value_t = Limits::default().header_timeout_ms)]
    header_timeout_ms: u64,
}

/// A `chs serve` that passed its checks: what the server is built from.
pub struct ServeConfig {
    /// Host and port to listen on (resolved when the listener binds).
    bind: String,
    port: u16,
    model: PathBuf,
    ort_threads: usize,
    inference_sessions: usize,
    workers: usize,
    demo: bool,
    /// Where sessions are stored; `None`: in memory only (`--ephemeral`).
    store: Option<StoreAt>,
    /// This node in a store shared with others.
    node: Node,
    skip_broken: bool,
    tokens: Vec<String>,
    cors_origins: Vec<axum::http::HeaderValue>,
    log_filter: EnvFilter,
    log_json: bool,
    limits: Limits,
}

impl TryFrom<ServeArgs> for ServeConfig {
    type Error = String;

    fn try_from(a: ServeArgs) -> Result<Self, String> {
        let log_filter = EnvFilter::try_new(&a.log_level)
            .map_err(|e| format!("--log-level {:?}: {e}", a.log_level))?;
        let limits = Limits {
            max_body_bytes: a.max_body_bytes,
            max_cells: a.max_cells,
            max_agents: a.max_agents,
            max_agent_cells: a.max_agent_cells,
            max_sessions: a.max_sessions,
            max_concurrency: a.max_concurrency,
            request_timeout_ms: a.request_timeout_ms,
            ws_buffer: a.ws_buffer,
            max_websockets: a.max_websockets,
            header_timeout_ms: a.header_timeout_ms,
        };
        for (name, v) in [
            ("--max-body-bytes", limits.max_body_bytes),
            ("--max-cells", limits.max_cells),
            ("--max-agents", limits.max_agents),
            ("--max-sessions", limits.max_sessions),
            ("--max-concurrency", limits.max_concurrency),
            ("--request-timeout-ms", limits.request_timeout_ms),
            ("--ws-buffer", limits.ws_buffer),
            ("--max-websockets", limits.max_websockets),
            ("--max-agent-cells", limits.max_agent_cells),
            ("--header-timeout-ms", limits.header_timeout_ms),
        ] {
            if v == 0 {
                return Err(format!("{name} must be positive"));
            }
        }
        if a.tokens.iter().any(|t| t.trim().is_empty()) {
            return Err("--token / CHS_TOKENS: empty token".into());
        }
        let cors_origins = a
            .cors_origins
            .iter()
            .filter(|o| !o.trim().is_empty())
            .map(|o| origin(o.trim()))
            .collect::<Result<Vec<_>, String>>()?;
        let defaults = Node::default();
        let node = Node {
            id: a.node_id.unwrap_or(defaults.id),
            advertise: a
                .advertise
                .map(|s| s.trim().trim_end_matches('/').to_string())
                .filter(|s| !s.is_empty()),
            lease_ttl: std::time::Duration::from_millis(a.lease_ttl_ms),
            renew_every: std::time::Duration::from_millis(a.renew_ms),
        };
        node.check().map_err(|e| e.to_string())?;
        Ok(ServeConfig {
            node,
            bind: a.bind,
            port: a.port,
            model: a.model,
            ort_threads: a.ort_threads,
            inference_sessions: a.inference_sessions,
            workers: match a.workers {
                0 => chs::http::default_workers(),
                n => n,
            },
            demo: a.demo,
            store: match (a.ephemeral, a.store.filter(|s| !s.trim().is_empty())) {
                (true, Some(_)) => {
                    return Err("--ephemeral and --store / CHS_STORE: choose one".into())
                }
                (true, None) => None,
                (false, Some(url)) => Some(StoreAt::parse_url(&url).map_err(|e| e.to_string())?),
                (false, None) => Some(StoreAt::Dir(a.data_dir)),
            },
            skip_broken: a.skip_broken,
            tokens: a.tokens,
            cors_origins,
            log_filter,
            log_json: a.log_json,
            limits,
        })
    }
}

/// An allow-listed origin: `scheme://host[:port]`, as browsers send it in `Origin`.
fn origin(o: &str) -> Result<axum::http::HeaderValue, String> {
    let bad = |why: &str| format!("--cors-origin {o:?}: {why} (e.g. https://ops.example.com)");
    let rest = o
        .strip_prefix("http://")
        .or_else(|| o.strip_prefix("https://"))
        .ok_or_else(|| bad("must start with http:// or https://"))?;
    if rest.is_empty() || rest.contains('/') || rest.contains(char::is_whitespace) {
        return Err(bad(
            "an origin is a scheme and a host (and port), with no path",
        ));
    }
    axum::http::HeaderValue::from_str(o).map_err(|_| bad("not a valid header value"))
}

/// Serves until SIGINT / SIGTERM.
pub fn run(c: ServeConfig) -> Result<(), String> {
    init_logging(&c);
    let model = super::model::load_model(&c.model, c.ort_threads, c.inference_sessions)
        .map_err(|e| format!("cannot serve without the policy: {e}"))?;
    let model_name = c.model.display().to_string();
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .map_err(|e| format!("cannot start the async runtime: {e}"))?;
    warn_about_settings(&c);
    // Inside the runtime: recovered simulated sessions restart their clocks.
    let (registry, _recovered) = rt
        .block_on(async {
            Registry::open_as(
                Arc::new(model),
                c.limits,
                c.store.as_ref(),
                &c.node,
                c.skip_broken,
            )
        })
        .map_err(|e| e.to_string())?;
    rt.block_on(async move {
        let state = chs::http::AppState::new(registry.clone(), c.tokens.clone(), model_name)
            .with_cors_origins(c.cors_origins.clone())
            .with_workers(c.workers);
        let listener = tokio::net::TcpListener::bind((c.bind.as_str(), c.port))
            .await
            .map_err(|e| format!("cannot listen on {}:{}: {e}", c.bind, c.port))?;
        let addr = listener
            .local_addr()
            .map_err(|e| format!("no local address: {e}"))?;
        let host = if addr.ip().is_unspecified() {
            format!("127.0.0.1:{}", addr.port())
        } else {
            addr.to_string()
        };
        announce(&c, &registry, &host).await?;
        let served = chs::http::serve(listener, state, chs::http::shutdown_signal()).await;
        // Requests are done (or the server failed): the other nodes may take over now.
        let retiring = registry.clone();
        let _ = tokio::task::spawn_blocking(move || retiring.retire()).await;
        served.map_err(|e| format!("server failed: {e}"))?;
        tracing::info!("stopped");
        Ok::<(), String>(())
    })
}

/// Logs as text or JSON lines, filtered by `--log`.
fn init_logging(c: &ServeConfig) {
    let builder = tracing_subscriber::fmt()
        .with_env_filter(c.log_filter.clone())
        .with_target(false);
    if c.log_json {
        builder.json().init();
    } else {
        builder.init();
    }
}

/// Warnings about settings an operator may not mean: no store, an unused `--advertise`,
/// no token.
fn warn_about_settings(c: &ServeConfig) {
    if c.store.is_none() {
        tracing::warn!("--ephemeral: sessions are kept in memory only");
    }
    if c.node.advertise.is_some() && !matches!(c.store, Some(StoreAt::Postgres(_))) {
        tracing::warn!(
            "--advertise is for nodes sharing a PostgreSQL store (--store): ignored on a \
             single node's own store"
        );
    }
    if c.tokens.is_empty() {
        tracing::warn!(
            "no --token / CHS_TOKENS: the service is open to anyone who can reach {}:{}",
            c.bind,
            c.port
        );
    }
}

/// Prints where the service listens, the demo session (created with `--demo` on an empty
/// registry) or how many sessions were recovered, and where the API is.
async fn announce(c: &ServeConfig, registry: &Arc<Registry>, host: &str) -> Result<(), String> {
    println!(
        "chs {} listening on http://{host}",
        env!("CARGO_PKG_VERSION")
    );
    if c.demo && registry.is_empty() {
        let owner = c.tokens.first().map(|t| chs::session::store::owner_key(t));
        let reg = registry.clone();
        let h = tokio::task::spawn_blocking(move || reg.create(chs::http::demo_session(), owner))
            .await
            .map_err(|e| format!("demo session: {e}"))?
            .map_err(|e| format!("demo session: {e}"))?;
        let token = if c.tokens.is_empty() {
            String::new()
        } else {
            "?token=<your token>".into()
        };
        println!("demo session: http://{host}/sessions/{}{token}", h.id);
    } else if !registry.is_empty() {
        println!(
            "{} session(s) recovered; viewer: http://{host}/",
            registry.len()
        );
    }
    println!("API: http://{host}/openapi.json   health: http://{host}/healthz");
    use std::io::Write;
    let _ = std::io::stdout().flush();
    Ok(())
}
