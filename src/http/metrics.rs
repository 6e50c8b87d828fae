//! `/metrics` in the Prometheus text format: request counts and latency histograms per
//! route, sessions, steps, and time spent planning and in policy inference.
//!
//! A handful of counters does not need a metrics framework: atomics and one mutex-guarded
//! map keyed by (method, route, status), locked for a few instructions per request.

use std::collections::BTreeMap;
use std::fmt::Write;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;

/// Upper bounds of the latency buckets, seconds.
const BUCKETS: [f64; 12] = [
    0.0005, 0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 5.0,
];

/// A fixed-bucket histogram.
#[derive(Default)]
pub struct Histogram {
    counts: [AtomicU64; BUCKETS.len()],
    count: AtomicU64,
    /// Microseconds.
    sum_us: AtomicU64,
}

impl Histogram {
    pub fn observe(&self, seconds: f64) {
        for (b, c) in BUCKETS.iter().zip(&self.counts) {
            if seconds <= *b {
                c.fetch_add(1, Ordering::Relaxed);
            }
        }
        self.count.fetch_add(1, Ordering::Relaxed);
        self.sum_us
            .fetch_add((seconds * 1e6) as u64, Ordering::Relaxed);
    }

    fn render(&self, out: &mut String, name: &str, labels: &str) {
        let sep = if labels.is_empty() { "" } else { "," };
        for (b, c) in BUCKETS.iter().zip(&self.counts) {
            let _ = writeln!(
                out,
                "{name}_bucket{{{labels}{sep}le=\"{b}\"}} {}",
                c.load(Ordering::Relaxed)
            );
        }
        let n = self.count.load(Ordering::Relaxed);
        let _ = writeln!(out, "{name}_bucket{{{labels}{sep}le=\"+Inf\"}} {n}");
        let brace = |s: &str| {
            if s.is_empty() {
                String::new()
            } else {
                format!("{{{s}}}")
            }
        };
        let _ = writeln!(
            out,
            "{name}_sum{} {}",
            brace(labels),
            self.sum_us.load(Ordering::Relaxed) as f64 / 1e6
        );
        let _ = writeln!(out, "{name}_count{} {n}", brace(labels));
    }
}

/// The server's metrics.
#[derive(Default)]
pub struct Metrics {
    requests: Mutex<BTreeMap<(String, String, u16), u64>>,
    latency: Mutex<BTreeMap<String, std::sync::Arc<Histogram>>>,
    /// Planning time of one step inside a session (lock held), all sessions.
    pub step_seconds: Histogram,
    /// Policy inference time, microseconds, all sessions.
    pub inference_us: AtomicU64,
    pub ws_connections: AtomicU64,
    pub ws_lagged_events: AtomicU64,
    /// Step budgets, all sessions: steps cut, then each fallback ([`BUDGET_KINDS`]).
    budget_cut_steps: AtomicU64,
    budget: [AtomicU64; BUDGET_KINDS.len()],
    /// The never-stuck fallback, all sessions: searches for stalled groups, and the
    /// agent-steps they drove.
    fallback_searches: AtomicU64,
    fallback_agent_steps: AtomicU64,
}

/// The fallbacks of a step budget, as `kind` labels of `chs_step_budget_fallbacks_total`.
const BUDGET_KINDS: [&str; 5] = [
    "kept_plan",
    "no_plan",
    "no_network",
    "flow_postponed",
    "swap_skipped",
];

impl Metrics {
    /// Records one request on `route` (the route template, not the path).
    pub fn record(&self, method: &str, route: &str, status: u16, seconds: f64) {
        if let Ok(mut m) = self.requests.lock() {
            *m.entry((method.to_string(), route.to_string(), status))
                .or_default() += 1;
        }
        let h = match self.latency.lock() {
            Ok(mut m) => m.entry(route.to_string()).or_default().clone(),
            Err(_) => return,
        };
        h.observe(seconds);
    }

    /// Counts one step's budget fallbacks.
    pub fn record_budget(&self, f: &chs_api::BudgetFallbacks) {
        self.budget_cut_steps
            .fetch_add(f.cut_steps, Ordering::Relaxed);
        let counts = [
            f.kept_plan,
            f.no_plan,
            f.no_network,
            f.flow_postponed,
            f.swap_skipped,
        ];
        for (c, n) in self.budget.iter().zip(counts) {
            c.fetch_add(n, Ordering::Relaxed);
        }
    }

    /// Counts one step's never-stuck fallback: searches started, agents it drove.
    pub fn record_fallback(&self, searches: u64, agents: u64) {
        self.fallback_searches
            .fetch_add(searches, Ordering::Relaxed);
        self.fallback_agent_steps
            .fetch_add(agents, Ordering::Relaxed);
    }

    /// The exposition text.
    pub fn render(&self, sessions: usize, steps: u64) -> String {
        let mut out = String::new();
        self.render_http(&mut out);
        out.push_str(
            "# HELP chs_sessions Sessions held by the server.\n# TYPE chs_sessions gauge\n",
        );
        let _ = writeln!(out, "chs_sessions {sessions}");
        out.push_str(
            "# HELP chs_steps_total Steps taken by all sessions.\n# TYPE chs_steps_total counter\n",
        );
        let _ = writeln!(out, "chs_steps_total {steps}");
        self.render_planning(&mut out);
        self.render_ws(&mut out);
        out
    }

    /// Requests by method, route and status, and their latency by route.
    fn render_http(&self, out: &mut String) {
        out.push_str("# HELP chs_http_requests_total HTTP requests by method, route and status.\n");
        out.push_str("# TYPE chs_http_requests_total counter\n");
        if let Ok(m) = self.requests.lock() {
            for ((method, route, status), n) in m.iter() {
                let _ = writeln!(
                    out,
                    "chs_http_requests_total{{method=\"{method}\",route=\"{route}\",status=\"{status}\"}} {n}"
                );
            }
        }
        out.push_str("# HELP chs_http_request_duration_seconds HTTP request latency by route.\n");
        out.push_str("# TYPE chs_http_request_duration_seconds histogram\n");
        if let Ok(m) = self.latency.lock() {
            for (route, h) in m.iter() {
                h.render(
                    out,
                    "chs_http_request_duration_seconds",
                    &format!("route=\"{route}\""),
                );
            }
        }
    }

    /// Planning: step time, inference time, the step budget and the never-stuck fallback.
    fn render_planning(&self, out: &mut String) {
        out.push_str("# HELP chs_step_duration_seconds Planning time of one session step.\n");
        out.push_str("# TYPE chs_step_duration_seconds histogram\n");
        self.step_seconds
            .render(out, "chs_step_duration_seconds", "");
        out.push_str("# HELP chs_policy_inference_seconds_total Time spent in ONNX Runtime.\n");
        out.push_str("# TYPE chs_policy_inference_seconds_total counter\n");
        let _ = writeln!(
            out,
            "chs_policy_inference_seconds_total {}",
            self.inference_us.load(Ordering::Relaxed) as f64 / 1e6
        );
        out.push_str(
            "# HELP chs_step_budget_cut_steps_total Steps whose planning did not all fit their budget.\n\
             # TYPE chs_step_budget_cut_steps_total counter\n",
        );
        let _ = writeln!(
            out,
            "chs_step_budget_cut_steps_total {}",
            self.budget_cut_steps.load(Ordering::Relaxed)
        );
        out.push_str(
            "# HELP chs_step_budget_fallbacks_total What step budgets fell back to, by kind.\n\
             # TYPE chs_step_budget_fallbacks_total counter\n",
        );
        for (kind, c) in BUDGET_KINDS.iter().zip(&self.budget) {
            let _ = writeln!(
                out,
                "chs_step_budget_fallbacks_total{{kind=\"{kind}\"}} {}",
                c.load(Ordering::Relaxed)
            );
        }
        out.push_str(
            "# HELP chs_fallback_searches_total Searches the never-stuck fallback started for stalled groups.\n\
             # TYPE chs_fallback_searches_total counter\n",
        );
        let _ = writeln!(
            out,
            "chs_fallback_searches_total {}",
            self.fallback_searches.load(Ordering::Relaxed)
        );
        out.push_str(
            "# HELP chs_fallback_agent_steps_total Agent-steps the never-stuck fallback drove.\n\
             # TYPE chs_fallback_agent_steps_total counter\n",
        );
        let _ = writeln!(
            out,
            "chs_fallback_agent_steps_total {}",
            self.fallback_agent_steps.load(Ordering::Relaxed)
        );
    }

    /// WebSocket connections and the events slow ones lost.
    fn render_ws(&self, out: &mut String) {
        out.push_str("# HELP chs_ws_connections Open WebSocket connections.\n# TYPE chs_ws_connections gauge\n");
        let _ = writeln!(
            out,
            "chs_ws_connections {}",
            self.ws_connections.load(Ordering::Relaxed)
        );
        out.push_str(
            "# HELP chs_ws_lagged_events_total Events dropped for slow WebSocket consumers.\n",
        );
        out.push_str("# TYPE chs_ws_lagged_events_total counter\n");
        let _ = writeln!(
            out,
            "chs_ws_lagged_events_total {}",
            self.ws_lagged_events.load(Ordering::Relaxed)
        );
    }
}
