//! Crash fuzzing through the real router (`chs::http::router`, driven with `oneshot`, the
//! shipped model through ONNX Runtime): generated create bodies (inline rows, MovingAI map
//! text with odd or lying headers, generated maps at extreme sizes, densities and seeds,
//! agent lists with duplicates, starts off the map or on walls, huge counts, every config
//! option at its edges), then a few operations on each created session: steps whose
//! reports are derived from the last answer (the robots carried the actions out, or did
//! not) and then mutated (unknown or duplicate agents, jumps, positions off the map,
//! windows of the wrong size or with odd characters, new goals, holds, cell changes, `seq`
//! retried, skipped or huge), fleet and map changes, reads, the clock, and the delete.
//!
//! Every answer is checked: never a 5xx (nor a panic), a 4xx is always an
//! `application/problem+json` document whose `status` is the answer's (a 422 names its
//! `field`), a 2xx decodes as what the document says (every cell within the map, and
//! within the document's 4095; a shielded joint action sends no two robots into one cell).
//! After a refused step, fleet change or goal, the session is as it was (its `seq`, step
//! and positions). A second target sends the same bodies with random byte edits.
//!
//! Each case is drawn from one seed (proptest keeps the seeds of failures in
//! `proptest-regressions/`); a failure prints every request and answer of its case.
//! `PROPTEST_CASES` sets the cases of each target (CI: 500 each):
//! `PROPTEST_CASES=100000 nice cargo test --release --test fuzz_http -- --nocapture`.

mod common;

use axum::body::Body;
use axum::http::{header, HeaderValue, Method, Request};
use chs_api as api;
use chs_api::limits::Limits;
use proptest::test_runner::{Config, FileFailurePersistence, TestCaseError, TestRunner};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::{json, Value};
use std::collections::{BTreeMap, HashMap, HashSet};
use std::fmt::Write as _;
use std::sync::{Mutex, OnceLock};
use std::time::Instant;
use tower::ServiceExt;

/// The server's limits here: small enough that every limit is reached by some case, large
/// enough that most sessions are accepted.
fn limits() -> Limits {
    Limits {
        max_body_bytes: 1 << 20,
        max_cells: 1 << 16,
        max_agents: 128,
        max_agent_cells: 1 << 22,
        max_sessions: 64,
        ..Default::default()
    }
}

/// Every cell of an answer must be within the document's bounds of a position.
const MAX_COORD: u64 = 4095;

fn runtime() -> &'static tokio::runtime::Runtime {
    static R: OnceLock<tokio::runtime::Runtime> = OnceLock::new();
    R.get_or_init(|| {
        tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .enable_all()
            .build()
            .unwrap()
    })
}

fn app() -> axum::Router {
    let registry = chs::session::registry::Registry::new(common::model(), limits());
    chs::http::router(chs::http::AppState::new(
        registry,
        Vec::new(),
        "fuzz".into(),
    ))
}

/// What the cases met, by operation and status (printed at the end of a run).
#[derive(Default)]
struct Stats {
    answers: BTreeMap<(String, u16), u64>,
    /// The fields named by 4xx answers, by operation (indices left out).
    fields: BTreeMap<String, u64>,
}

fn record(stats: &Mutex<Stats>, op: &str, status: u16) {
    *stats
        .lock()
        .unwrap()
        .answers
        .entry((op.to_string(), status))
        .or_default() += 1;
}

fn cases() -> u32 {
    std::env::var("PROPTEST_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(500)
}

/// Runs `case` on `cases()` seeds, then prints what the answers were.
fn fuzz(name: &str, case: fn(&mut Case) -> Result<(), String>) {
    let stats = Mutex::new(Stats::default());
    let app = app();
    let started = Instant::now();
    let mut runner = TestRunner::new(Config {
        cases: cases(),
        failure_persistence: Some(Box::new(FileFailurePersistence::Direct(
            "proptest-regressions/fuzz_http.txt",
        ))),
        // A case is its seed: shrinking the seed finds no smaller input.
        max_shrink_iters: 0,
        ..Config::default()
    });
    let result = runner.run(&proptest::num::u64::ANY, |seed| {
        let mut c = Case::new(seed, app.clone(), &stats);
        case(&mut c).map_err(|e| {
            TestCaseError::fail(format!("seed {seed}: {e}\n--- the case ---\n{}", c.log))
        })?;
        c.cleanup();
        Ok(())
    });
    let stats = stats.into_inner().unwrap();
    let mut by_op: BTreeMap<&str, Vec<String>> = BTreeMap::new();
    for ((op, status), n) in &stats.answers {
        by_op.entry(op).or_default().push(format!("{status}: {n}"));
    }
    eprintln!(
        "{name}: {} cases in {:.1} s",
        cases(),
        started.elapsed().as_secs_f64()
    );
    for (op, counts) in by_op {
        eprintln!("  {op:<14} {}", counts.join(", "));
    }
    let mut fields: Vec<_> = stats.fields.iter().collect();
    fields.sort_by(|a, b| b.1.cmp(a.1));
    let fields: Vec<String> = fields
        .iter()
        .take(30)
        .map(|(f, n)| format!("{f}: {n}"))
        .collect();
    eprintln!("  refusals by field (the 30 most): {}", fields.join("; "));
    if let Err(e) = result {
        panic!("{e}");
    }
}

#[test]
fn generated_sessions_and_steps_never_fail() {
    fuzz("generated", |c| c.session(false));
}

#[test]
fn byte_edited_bodies_never_fail() {
    fuzz("byte-edited", |c| c.session(true));
}

/// One answer of the router.
struct Answer {
    status: u16,
    content_type: Option<String>,
    body: Vec<u8>,
    json: Option<Value>,
}

/// What a case knows of the session it created (from the answers).
#[derive(Clone, Debug)]
struct Known {
    id: String,
    simulated: bool,
    height: u64,
    width: u64,
    obs_radius: u64,
    shield: bool,
    seq: u64,
    step: u64,
    /// Every agent's position, by id (active or not).
    positions: BTreeMap<String, (u64, u64)>,
    active: HashSet<String>,
    /// The last step's `next` of every agent it moved.
    next: HashMap<String, (u64, u64)>,
}

/// One case: its random source, the router, and a log of what it sent and got.
struct Case<'a> {
    rng: ChaCha8Rng,
    app: axum::Router,
    stats: &'a Mutex<Stats>,
    log: String,
    /// Free cells of the map the case asked for, where it knows them (rows, MovingAI text
    /// without lies), to place agents on them.
    free: Option<Vec<Vec<bool>>>,
    /// The height and width the case asked for (or claimed).
    dims: (u64, u64),
    sessions: Vec<String>,
    /// Half the cases are hostile: their create bodies carry odd values (edges, lies,
    /// duplicates, odd characters); the others are well formed, so that most of them make
    /// a session and the steps are fuzzed.
    hostile: bool,
}

impl<'a> Case<'a> {
    fn new(seed: u64, app: axum::Router, stats: &'a Mutex<Stats>) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let hostile = rng.random_bool(0.5);
        Case {
            hostile,
            rng,
            app,
            stats,
            log: String::new(),
            free: None,
            dims: (0, 0),
            sessions: Vec::new(),
        }
    }

    /// An odd value's chance: `p` in a hostile case, none in a well-formed one.
    fn odd(&mut self, p: f64) -> bool {
        self.hostile && self.chance(p)
    }

    fn chance(&mut self, p: f64) -> bool {
        self.rng.random_bool(p)
    }

    fn below(&mut self, n: u64) -> u64 {
        if n == 0 {
            0
        } else {
            self.rng.random_range(0..n)
        }
    }

    fn pick<T: Clone>(&mut self, xs: &[T]) -> T {
        xs[self.below(xs.len() as u64) as usize].clone()
    }

    // ---- sending and checking ----

    /// Sends one request and checks the answer's form: no 5xx, a problem document for
    /// every 4xx (its `status` the answer's; a 422 names its field), JSON where JSON is due.
    fn send(
        &mut self,
        op: &str,
        method: Method,
        uri: &str,
        body: Option<Vec<u8>>,
        headers: &[(&str, HeaderValue)],
    ) -> Result<Answer, String> {
        let shown = body
            .as_ref()
            .map(|b| {
                let s = String::from_utf8_lossy(b);
                match s.chars().count() > 2000 {
                    true => format!(
                        "{}... ({} bytes)",
                        s.chars().take(2000).collect::<String>(),
                        b.len()
                    ),
                    false => s.to_string(),
                }
            })
            .unwrap_or_default();
        let _ = writeln!(self.log, "> {method} {uri} {headers:?} {shown}");
        let body_ref = body.clone();
        let mut req = Request::builder().method(method).uri(uri);
        if body.is_some() {
            req = req.header(header::CONTENT_TYPE, "application/json");
        }
        for (k, v) in headers {
            req = req.header(*k, v.clone());
        }
        let req = req
            .body(body.map(Body::from).unwrap_or_else(Body::empty))
            .map_err(|e| format!("the request does not build: {e}"))?;
        let app = self.app.clone();
        let (status, content_type, body) = runtime().block_on(async move {
            let res = app.oneshot(req).await.unwrap();
            let status = res.status().as_u16();
            let ct = res
                .headers()
                .get(header::CONTENT_TYPE)
                .and_then(|v| v.to_str().ok())
                .map(str::to_string);
            let body = axum::body::to_bytes(res.into_body(), usize::MAX)
                .await
                .unwrap()
                .to_vec();
            (status, ct, body)
        });
        let text = String::from_utf8_lossy(&body);
        let shown: String = text.chars().take(1500).collect();
        let _ = writeln!(self.log, "< {status} {content_type:?} {shown}");
        record(self.stats, op, status);
        let json = serde_json::from_slice::<Value>(&body).ok();
        if status >= 500 {
            return Err(format!("{op} was answered {status}: {text}"));
        }
        if (400..500).contains(&status) {
            if content_type.as_deref() != Some("application/problem+json") {
                return Err(format!("{op}: a {status} of type {content_type:?}: {text}"));
            }
            let p: api::Problem = json
                .clone()
                .and_then(|v| serde_json::from_value(v).ok())
                .ok_or_else(|| format!("{op}: a {status} that is no problem document: {text}"))?;
            if p.status != status || p.detail.is_empty() || p.title.is_empty() {
                return Err(format!("{op}: a {status} with the problem {p:?}"));
            }
            let field: String = p
                .field
                .clone()
                .unwrap_or_else(|| format!("({status}, no field)"))
                .split('[')
                .map(|part| part.split_once(']').map_or(part, |(_, rest)| rest))
                .collect::<Vec<_>>()
                .join("[]");
            *self
                .stats
                .lock()
                .unwrap()
                .fields
                .entry(format!("{op} {status} {field}"))
                .or_default() += 1;
            // A 422 names its field, unless the body is no JSON object at all.
            let whole = body_ref
                .as_ref()
                .and_then(|b| serde_json::from_slice::<Value>(b).ok())
                .is_some_and(|v| !v.is_object());
            if status == 422 && p.field.is_none() && !whole {
                return Err(format!("{op}: a 422 that names no field: {p:?}"));
            }
        } else if status != 204 && json.is_none() {
            return Err(format!("{op}: a {status} that is not JSON: {text}"));
        }
        Ok(Answer {
            status,
            content_type,
            body,
            json,
        })
    }

    fn post(&mut self, op: &str, uri: &str, body: &Value) -> Result<Answer, String> {
        let bytes = serde_json::to_vec(body).unwrap();
        self.send(op, Method::POST, uri, Some(bytes), &[])
    }

    fn put(&mut self, op: &str, uri: &str, body: &Value) -> Result<Answer, String> {
        let bytes = serde_json::to_vec(body).unwrap();
        self.send(op, Method::PUT, uri, Some(bytes), &[])
    }

    fn get(&mut self, op: &str, uri: &str) -> Result<Answer, String> {
        self.send(op, Method::GET, uri, None, &[])
    }

    /// Deletes what the case created (a failed case leaves it, for its log).
    fn cleanup(&mut self) {
        for id in std::mem::take(&mut self.sessions) {
            let req = Request::builder()
                .method(Method::DELETE)
                .uri(format!("/v1/sessions/{id}"))
                .body(Body::empty())
                .unwrap();
            let app = self.app.clone();
            runtime().block_on(async move {
                let _ = app.oneshot(req).await;
            });
        }
    }

    // ---- the generators ----

    /// A number at an edge: 0, 1, small, a size boundary, the top of u32 and beyond, or
    /// negative, fractional, or not a number at all.
    fn edge_number(&mut self, typical: u64) -> Value {
        match self.below(16) {
            0 => json!(0),
            1 => json!(1),
            2 => json!(typical.saturating_sub(1)),
            3 => json!(typical + 1),
            4 => json!(u32::MAX),
            5 => json!(u32::MAX as u64 + 1),
            6 => json!(u64::MAX),
            7 => json!(-1),
            8 => json!(0.5),
            9 => json!(1e300),
            10 => json!("7"),
            11 => json!(null),
            12 => json!(4096),
            13 => json!(65536),
            _ => json!(typical),
        }
    }

    fn odd_char(&mut self) -> char {
        self.pick(&[
            '?',
            'x',
            ' ',
            '\t',
            'é',
            '\u{1F916}',
            '\0',
            '#',
            'w',
            '\u{feff}',
            '\r',
            '\n',
            '@',
            'g',
            '0',
            '.',
        ])
    }

    /// Map dimensions: mostly small, sometimes one or zero cells, large, beyond the limits,
    /// long and thin (a side beyond the document's 4096).
    fn dims(&mut self) -> (u64, u64) {
        let which = match self.hostile {
            true => self.below(20),
            false => 5 + self.below(15),
        };
        match which {
            0 => (0, self.below(5)),
            1 => (1, 1),
            2 => (1 + self.below(300), 1 + self.below(300)),
            3 => (1, 4000 + self.below(70_000)),
            4 => (4000 + self.below(70_000), 1),
            5 => (1 + self.below(4), 1 + self.below(4)),
            6 => (200 + self.below(100), 200 + self.below(100)),
            _ => (1 + self.below(24), 1 + self.below(24)),
        }
    }

    /// Free (false) and blocked cells of `h x w`, at a random density.
    fn cells(&mut self, h: u64, w: u64) -> Vec<Vec<bool>> {
        let density = self.pick(&[0.0, 0.0, 0.1, 0.3, 0.6, 1.0]);
        (0..h)
            .map(|_| (0..w).map(|_| self.rng.random_bool(density)).collect())
            .collect()
    }

    /// Rows of text for `cells`, in `free` and `blocked` characters, with odd characters
    /// and wrong lengths sometimes.
    fn rows_text(&mut self, cells: &[Vec<bool>], free: &[char], blocked: &[char]) -> Vec<String> {
        let mut rows: Vec<String> = cells
            .iter()
            .map(|r| {
                r.iter()
                    .map(|&b| match b {
                        true => self.pick(blocked),
                        false => self.pick(free),
                    })
                    .collect()
            })
            .collect();
        if !rows.is_empty() && self.odd(0.3) {
            // An odd character in one row.
            let k = self.below(rows.len() as u64) as usize;
            let mut chars: Vec<char> = rows[k].chars().collect();
            let at = self.below(chars.len() as u64 + 1) as usize;
            let ch = self.odd_char();
            if self.chance(0.5) || chars.is_empty() {
                chars.insert(at, ch);
            } else {
                let last = chars.len() - 1;
                chars[at.min(last)] = ch;
            }
            rows[k] = chars.into_iter().collect();
            self.free = None;
        }
        if !rows.is_empty() && self.odd(0.2) {
            // One row too long or too short.
            let k = self.below(rows.len() as u64) as usize;
            if self.chance(0.5) {
                rows[k].pop();
            } else {
                rows[k].push('.');
            }
            self.free = None;
        }
        if self.odd(0.1) {
            rows.push(String::new());
            self.free = None;
        }
        rows
    }

    /// A MovingAI `.map` text: its header's lines (`type`, `height`, `width`, `map`) right,
    /// missing, repeated, reordered or lying (odd, huge, negative, mismatched values), its
    /// rows as [`rows_text`] makes them, line ends `\n` or `\r\n`.
    fn movingai(&mut self, cells: &[Vec<bool>]) -> String {
        let (h, w) = (
            cells.len() as u64,
            cells.first().map_or(0, |r| r.len()) as u64,
        );
        let mut honest = true;
        let mut value = |c: &mut Self, real: u64| -> String {
            if !c.odd(0.3) {
                return real.to_string();
            }
            honest = false;
            c.pick(&[
                (real + 1).to_string(),
                real.saturating_sub(1).to_string(),
                "0".into(),
                "-1".into(),
                "4294967295".into(),
                "4294967296".into(),
                "18446744073709551616".into(),
                "1e3".into(),
                String::new(),
                "0x10".into(),
                format!("+{real}"),
                format!("{real} {real}"),
                "\u{0663}".into(),
                "NaN".into(),
                (real * 1000).to_string(),
            ])
        };
        let hv = value(self, h);
        let wv = value(self, w);
        let type_line = match self.odd(0.3) {
            false => "type octile".to_string(),
            true => self.pick(&[
                "type octile".to_string(),
                "type octile".into(),
                "type".into(),
                "type grid".into(),
                "TYPE octile".into(),
                " type  octile ".into(),
            ]),
        };
        let mut header = vec![type_line, format!("height {hv}"), format!("width {wv}")];
        if self.odd(0.1) {
            let k = self.below(header.len() as u64) as usize;
            header.remove(k);
            honest = false;
        }
        if self.odd(0.1) {
            let k = self.below(header.len() as u64) as usize;
            let line = header[k].clone();
            header.push(line);
        }
        if self.odd(0.1) {
            let a = self.below(header.len() as u64) as usize;
            let b = self.below(header.len() as u64) as usize;
            header.swap(a, b);
        }
        if self.odd(0.1) {
            header.push(self.pick(&["version 1".to_string(), "name x".into(), "#".into()]));
            honest = false;
        }
        if !self.odd(0.1) {
            let map_line = match self.odd(0.2) {
                false => "map".to_string(),
                true => self.pick(&["MAP".to_string(), "map extra".into(), " map".into()]),
            };
            header.push(map_line);
        } else {
            honest = false;
        }
        let rows = self.rows_text(cells, &['.', 'G', 'S'], &['@', 'O', 'T', 'W']);
        if !honest {
            self.free = None;
        }
        let eol = match self.chance(0.2) {
            true => "\r\n",
            false => "\n",
        };
        let mut text = header.join(eol);
        text.push_str(eol);
        text.push_str(&rows.join(eol));
        if self.chance(0.5) {
            text.push_str(eol);
        }
        if self.chance(0.05) {
            text.push_str("\n\n\n");
        }
        if self.odd(0.05) {
            // Trailing garbage after the rows.
            text.push_str("\n@@@@@@@@@@\n");
            self.free = None;
        }
        text
    }

    /// A `map` of a create body: rows, MovingAI text, a generated map, or something else.
    fn map(&mut self) -> Value {
        self.free = None;
        let (h, w) = self.dims();
        self.dims = (h, w);
        let kind = match self.hostile {
            true => self.below(10),
            false => self.below(9),
        };
        match kind {
            0..=3 => {
                let cells = self.cells(h, w);
                self.free = Some(cells.clone());
                let rows = self.rows_text(&cells, &['.', 'G', 'S'], &['#', '@', 'T', 'O']);
                let mut v = json!({"kind": "rows", "rows": rows});
                if self.odd(0.03) {
                    v["rows"] = json!([7, null]);
                }
                v
            }
            4..=6 => {
                let cells = self.cells(h, w);
                self.free = Some(cells.clone());
                let text = self.movingai(&cells);
                json!({"kind": "movingai", "text": text})
            }
            7 | 8 => {
                let generator = match self.odd(0.1) {
                    false => self.pick(&["random", "random", "maze", "warehouse"]),
                    true => "lorr",
                };
                let mut v = json!({"kind": "generate", "generator": generator});
                for (side, real) in [("height", h), ("width", w)] {
                    v[side] = match self.odd(0.4) {
                        false => json!(real),
                        true => self.edge_number(real),
                    };
                }
                if let (Some(h), Some(w)) = (v["height"].as_u64(), v["width"].as_u64()) {
                    self.dims = (h, w);
                }
                if self.chance(0.8) {
                    let which = match self.hostile {
                        true => self.below(10),
                        false => 8 + self.below(2),
                    };
                    v["density"] = match which {
                        0 => json!(0.9),
                        1 => json!(0.900001),
                        2 => json!(-0.1),
                        3 => json!(1.0),
                        4 => json!(1e308),
                        5 => json!(f64::MIN_POSITIVE),
                        6 => json!("0.2"),
                        7 => json!(0),
                        _ => json!(self.pick(&[0.0, 0.1, 0.2, 0.3, 0.5])),
                    };
                }
                if self.chance(0.8) {
                    v["seed"] = match self.odd(0.3) {
                        false => json!(self.rng.random::<u64>()),
                        true => self.edge_number(7),
                    };
                }
                if self.odd(0.05) {
                    v["corridor"] = json!(2);
                }
                v
            }
            _ => self.pick(&[
                json!({"kind": "ascii", "rows": ["..."]}),
                json!({"rows": ["..."]}),
                json!({"kind": "rows"}),
                json!({"kind": "rows", "rows": []}),
                json!({"kind": "movingai", "text": ""}),
                json!({"kind": "movingai", "text": "type octile\nheight 4294967295\nwidth 4294967295\nmap\n"}),
                json!({"kind": "movingai", "text": "type octile\nheight 1\nwidth 1\nmap\n.", "rows": []}),
                json!({"kind": "generate", "generator": "maze", "width": 1, "height": 1}),
                json!({"kind": "generate", "generator": "maze", "width": 2, "height": 4096}),
                json!({"kind": "generate", "generator": "warehouse", "width": 4096, "height": 16}),
                json!({"kind": "generate", "generator": "random", "width": 256, "height": 256, "density": 0.9}),
                json!("rows"),
                json!(null),
            ]),
        }
    }

    /// A cell for an agent: mostly a free one of the map the case knows, else anywhere in
    /// its dimensions, sometimes on a wall, off the map or at the top of u32.
    fn cell(&mut self) -> Value {
        let (h, w) = self.dims;
        let odd = match self.odd(0.2) {
            true => self.below(9),
            false => 9 + self.below(16),
        };
        match odd {
            0 => return json!({"row": h, "col": 0}),
            1 => return json!({"row": 0, "col": w}),
            2 => return json!({"row": u32::MAX, "col": u32::MAX}),
            3 => return json!({"row": -1, "col": 0}),
            4 => return json!({"row": 4096, "col": 4096}),
            5 => return json!({"row": 0}),
            6 => return json!({"row": 0, "col": 0, "z": 1}),
            _ => {}
        }
        if let Some(free) = &self.free {
            let cells: Vec<(usize, usize)> = free
                .iter()
                .enumerate()
                .flat_map(|(r, row)| {
                    row.iter()
                        .enumerate()
                        .filter(|(_, b)| !**b)
                        .map(move |(c, _)| (r, c))
                })
                .collect();
            if !cells.is_empty() && odd > 8 {
                let (r, c) = cells[self.below(cells.len() as u64) as usize];
                return json!({"row": r, "col": c});
            }
        }
        json!({"row": self.below(h.max(1)), "col": self.below(w.max(1))})
    }

    /// A cell not in `used` (free where the map is known), added to it; any cell after
    /// 20 tries.
    fn distinct_cell(&mut self, used: &mut HashSet<(u64, u64)>) -> Value {
        let mut v = self.cell();
        for _ in 0..20 {
            let rc = (
                v["row"].as_u64().unwrap_or(0),
                v["col"].as_u64().unwrap_or(0),
            );
            if used.insert(rc) {
                break;
            }
            v = self.cell();
        }
        v
    }

    fn agent_id(&mut self, k: usize) -> String {
        let which = match self.odd(0.1) {
            true => self.below(9),
            false => 29,
        };
        match which {
            0 => String::new(),
            1 => "r 1".into(),
            2 => "x".repeat(65),
            3 => "x".repeat(64),
            4 => "\u{1F916}".into(),
            5 => "a0".into(),
            6 => "ws".into(),
            7 => "a/b".into(),
            8 => "..".into(),
            _ => format!("r{k}"),
        }
    }

    /// An agent list: a few robots mostly, sometimes none, many or more than the limit,
    /// with duplicate ids and starts, starts off the map or on walls, missing fields.
    fn agents(&mut self, first: usize) -> Vec<Value> {
        let which = match self.hostile {
            true => self.below(20),
            false => 1 + self.below(19),
        };
        let n = match which {
            0 => 0,
            1 => 40 + self.below(30),
            2 if self.hostile => 125 + self.below(8),
            3 if self.hostile => 300,
            _ => 1 + self.below(8),
        } as usize;
        let mut out: Vec<Value> = Vec::with_capacity(n);
        let (mut starts, mut goals) = (HashSet::new(), HashSet::new());
        for k in first..first + n {
            let (start, goal) = (
                self.distinct_cell(&mut starts),
                self.distinct_cell(&mut goals),
            );
            let mut a = json!({"id": self.agent_id(k), "start": start, "goal": goal});
            let which = match self.odd(0.1) {
                true => self.below(7),
                false => 39,
            };
            match which {
                0 if !out.is_empty() => a["id"] = out[out.len() - 1]["id"].clone(),
                1 if !out.is_empty() => a["start"] = out[out.len() - 1]["start"].clone(),
                2 if !out.is_empty() => a["goal"] = out[out.len() - 1]["goal"].clone(),
                3 => a["goal"] = a["start"].clone(),
                4 => {
                    a.as_object_mut().unwrap().remove("goal");
                }
                5 => a["speed"] = json!(1),
                6 => a["id"] = json!(7),
                _ => {}
            }
            out.push(a);
        }
        out
    }

    /// A config with a random subset of the options, each at an edge or a usual value.
    fn config(&mut self) -> Value {
        let mut c = serde_json::Map::new();
        let put = |c: &mut serde_json::Map<String, Value>, k: &str, v: Value| {
            c.insert(k.to_string(), v);
        };
        let numbers: [(&str, u64); 6] = [
            ("obs_radius", 4),
            ("crowd_range", 4),
            ("crowd_threshold", 4),
            ("share_period", 1),
            ("share_range", 5),
            ("max_steps", 64),
        ];
        for (k, typical) in numbers {
            if self.chance(0.25) {
                let v = match self.odd(0.5) {
                    false => json!(self.pick(&[1, 2, 3, 4, 10, typical])),
                    true => self.edge_number(typical),
                };
                put(&mut c, k, v);
            }
        }
        let choices: [(&str, &[&str]); 7] = [
            ("knowledge", &["full", "shared", "local", "none"]),
            ("crowd_policy", &["planner", "learned", "learned", "oracle"]),
            ("sampling", &["sample", "argmax", "greedy"]),
            ("on_target", &["finish", "nothing", "restart", "vanish"]),
            (
                "collision",
                &["priority", "block_both", "soft", "blockboth"],
            ),
            ("execution", &["simultaneous", "sequential", "parallel"]),
            ("world", &["x"]),
        ];
        for (k, values) in choices {
            if k != "world" && self.chance(0.25) {
                let n = values.len() - usize::from(!self.hostile);
                let v = json!(self.pick(&values[..n]));
                put(&mut c, k, v);
            }
        }
        for k in ["loop_detection", "shield"] {
            if self.chance(0.2) {
                let v = match self.odd(0.1) {
                    false => json!(self.chance(0.5)),
                    true => json!(1),
                };
                put(&mut c, k, v);
            }
        }
        if self.odd(0.3) {
            let v = self.pick(&[
                json!(9),
                json!(10),
                json!(50),
                json!(60000),
                json!(60001),
                json!(u64::MAX),
                json!(null),
            ]);
            put(&mut c, "step_interval_ms", v);
        }
        if self.chance(0.15) {
            let v = match self.odd(0.7) {
                false => self.pick(&[json!(1), json!(20), json!(0.1)]),
                true => self.pick(&[
                    json!(0.09),
                    json!(0.1),
                    json!(1),
                    json!(20),
                    json!(60000),
                    json!(60000.5),
                    json!(1e300),
                    json!(-1),
                    json!(null),
                ]),
            };
            put(&mut c, "step_budget_ms", v);
        }
        if self.chance(0.15) {
            let v = match self.odd(0.5) {
                false => json!(self.rng.random::<u64>()),
                true => self.edge_number(1),
            };
            put(&mut c, "seed", v);
        }
        if self.odd(0.04) {
            put(&mut c, "turbo", json!(true));
        }
        Value::Object(c)
    }

    /// A create body.
    fn create_body(&mut self) -> Value {
        let mut body = json!({"map": self.map()});
        let mut simulated = false;
        match self.below(10) {
            0..=2 => {
                body["world"] = json!("simulated");
                simulated = true;
            }
            3 => body["world"] = json!("external"),
            4 if self.odd(0.2) => body["world"] = json!("both"),
            _ => {}
        }
        if self.chance(0.85) {
            body["agents"] = json!(self.agents(0));
        }
        if self.chance(0.2) {
            let which = match self.hostile {
                true => self.below(8),
                false => 4 + self.below(4),
            };
            let count = match which {
                0 => json!(0),
                1 => json!(129),
                2 => json!(u32::MAX),
                3 => json!(-3),
                4 => json!(128),
                _ => json!(1 + self.below(16)),
            };
            let seed = json!(self.rng.random::<u64>());
            body["random_agents"] = json!({"count": count, "seed": seed});
        }
        if self.chance(0.7) {
            let mut config = self.config();
            if !self.hostile {
                // What only the other kind of world has.
                let c = config.as_object_mut().unwrap();
                match simulated {
                    true => c.remove("execution"),
                    false => c.remove("step_interval_ms"),
                };
                if !simulated && c.get("on_target") == Some(&json!("restart")) {
                    c.remove("on_target");
                }
            }
            body["config"] = config;
        }
        if self.odd(0.2) {
            body["name"] = json!(self.pick(&[
                "hall".to_string(),
                "n".repeat(100),
                "n".repeat(101),
                "\u{1F916}".repeat(100),
                String::new(),
            ]));
        }
        body
    }

    /// Random byte edits (flips, inserts of JSON's punctuation, deletes, truncation, a
    /// duplicated slice) of a body.
    fn edit_bytes(&mut self, mut v: Vec<u8>) -> Vec<u8> {
        for _ in 0..1 + self.below(3) {
            let n = v.len().max(1) as u64;
            match self.below(5) {
                0 if !v.is_empty() => {
                    let i = self.below(n) as usize;
                    v[i] ^= self.rng.random::<u8>();
                }
                1 => {
                    let i = self.below(v.len() as u64 + 1) as usize;
                    let b = self.pick(&b"{}[]\",:.#@0123456789-e\n \\"[..]);
                    v.insert(i, b);
                }
                2 if !v.is_empty() => {
                    v.remove(self.below(n) as usize);
                }
                3 => {
                    let i = self.below(v.len() as u64 + 1) as usize;
                    v.truncate(i);
                }
                4 if !v.is_empty() => {
                    let (a, b) = (self.below(n) as usize, self.below(n) as usize);
                    // At most 4 KiB duplicated, so that bodies stay small.
                    let (lo, hi) = (a.min(b), a.max(b).min(a.min(b) + 4096));
                    let piece = v[lo..hi].to_vec();
                    v.splice(hi..hi, piece);
                }
                _ => {}
            }
        }
        v
    }

    // ---- a case ----

    /// Creates a session from a generated body (byte-edited with `edit`), then runs a few
    /// operations on it, then deletes it.
    fn session(&mut self, edit: bool) -> Result<(), String> {
        let body = self.create_body();
        let mut bytes = serde_json::to_vec(&body).unwrap();
        if edit && self.chance(0.5) {
            bytes = self.edit_bytes(bytes);
        }
        let mut headers = Vec::new();
        if self.chance(0.1) {
            let fresh = format!("k{}", self.rng.random::<u64>());
            let key = match self.hostile {
                false => fresh.clone(),
                true => self.pick(&[
                    "k-1".to_string(),
                    "x".repeat(256),
                    "k 1".into(),
                    String::new(),
                    fresh,
                ]),
            };
            if let Ok(v) = HeaderValue::from_str(&key) {
                headers.push(("idempotency-key", v));
            }
        }
        let a = self.send(
            "create",
            Method::POST,
            "/v1/sessions",
            Some(bytes),
            &headers,
        )?;
        if a.status != 201 {
            return Ok(());
        }
        let state: api::SessionState = decode(&a, "create")?;
        let id = state.session.id.to_string();
        self.sessions.push(id.clone());
        let mut known = self.known(&state)?;
        for _ in 0..self.below(12) {
            match self.below(20) {
                0..=10 => self.step(&mut known, edit)?,
                11 => self.add_agents(&mut known)?,
                12 => self.remove_agent(&mut known)?,
                13 => self.set_goal(&mut known)?,
                14 => self.update_cells(&mut known)?,
                15 => self.clock(&mut known)?,
                16 => {
                    let since = self.pick(&[
                        "".to_string(),
                        "?since=0".into(),
                        "?since=1".into(),
                        format!("?since={}", u64::MAX),
                        "?since=-1".into(),
                        "?since=x".into(),
                        "?until=1".into(),
                    ]);
                    let a = self.get("map", &format!("/v1/sessions/{id}/map{since}"))?;
                    if a.status == 200 {
                        let m: api::MapView = decode(&a, "map")?;
                        let _ = m;
                    }
                }
                17 => {
                    let a = self.get("metrics", &format!("/v1/sessions/{id}/metrics"))?;
                    if a.status != 200 {
                        return Err(format!("metrics answered {}", a.status));
                    }
                    decode::<api::SessionMetrics>(&a, "metrics")?;
                }
                _ => {
                    self.refresh(&mut known)?;
                }
            }
        }
        let a = self.send(
            "delete",
            Method::DELETE,
            &format!("/v1/sessions/{id}"),
            None,
            &[],
        )?;
        if a.status != 204 {
            return Err(format!("delete answered {}", a.status));
        }
        self.sessions.retain(|s| *s != id);
        let a = self.get("get", &format!("/v1/sessions/{id}"))?;
        if a.status != 404 {
            return Err(format!("a deleted session answered {}", a.status));
        }
        Ok(())
    }

    /// What the case knows of a session from its state.
    fn known(&mut self, state: &api::SessionState) -> Result<Known, String> {
        check_state(state)?;
        Ok(Known {
            id: state.session.id.to_string(),
            simulated: state.session.world == api::World::Simulated,
            height: state.session.height as u64,
            width: state.session.width as u64,
            obs_radius: state.config.obs_radius as u64,
            shield: state.config.shield,
            seq: state.session.seq,
            step: state.session.step as u64,
            positions: state
                .agents
                .iter()
                .map(|a| (a.id.clone(), (a.position.row as u64, a.position.col as u64)))
                .collect(),
            active: state
                .agents
                .iter()
                .filter(|a| a.active)
                .map(|a| a.id.clone())
                .collect(),
            next: HashMap::new(),
        })
    }

    /// Reads the session's state; for an external world, checks that nothing changed
    /// behind the case's back when `unchanged` (after a refusal).
    fn refresh(&mut self, known: &mut Known) -> Result<api::SessionState, String> {
        let a = self.get("get", &format!("/v1/sessions/{}", known.id))?;
        if a.status != 200 {
            return Err(format!("the session answered {}", a.status));
        }
        let state: api::SessionState = decode(&a, "get")?;
        let next = std::mem::take(&mut known.next);
        *known = self.known(&state)?;
        known.next = next;
        Ok(state)
    }

    /// After a refused change: the session is as it was (external worlds; a simulated one
    /// may step by itself).
    fn unchanged(&mut self, known: &mut Known, what: &str) -> Result<(), String> {
        let before = known.clone();
        self.refresh(known)?;
        if before.simulated {
            return Ok(());
        }
        if (known.seq, known.step) != (before.seq, before.step)
            || known.positions != before.positions
        {
            return Err(format!(
                "a refused {what} changed the session: seq {} step {} {:?} -> seq {} step {} {:?}",
                before.seq, before.step, before.positions, known.seq, known.step, known.positions
            ));
        }
        Ok(())
    }

    /// A sensing window for radius `r`: right, or of the wrong size, or with odd characters.
    fn window(&mut self, r: u64) -> Value {
        let side = 2 * r + 1;
        let mut rows: Vec<String> = (0..side)
            .map(|_| {
                (0..side)
                    .map(|_| self.pick(&['.', '.', '.', '#', '?']))
                    .collect()
            })
            .collect();
        match self.below(40) {
            0 => {
                rows.pop();
            }
            1 => rows.push(".".repeat(side as usize)),
            2 => {
                let k = self.below(side) as usize;
                rows[k].push('.');
            }
            3 => {
                let k = self.below(side) as usize;
                let ch = self.odd_char();
                rows[k] = rows[k]
                    .chars()
                    .enumerate()
                    .map(|(i, c)| if i == 0 { ch } else { c })
                    .collect();
            }
            4 => rows.clear(),
            5 => return json!(["."]),
            _ => {}
        }
        json!(rows)
    }

    /// One step: the reports derived from the last answer (the robots carried its actions
    /// out, or stood still), then mutated.
    fn step(&mut self, known: &mut Known, edit: bool) -> Result<(), String> {
        self.dims = (known.height, known.width);
        self.free = None;
        let carried = self.chance(0.8);
        let mut reports = Vec::new();
        let mut moved: BTreeMap<String, (u64, u64)> = BTreeMap::new();
        if !known.simulated {
            let ids: Vec<String> = known.positions.keys().cloned().collect();
            for id in ids {
                if !known.active.contains(&id) && self.chance(0.7) {
                    continue;
                }
                if self.chance(0.05) {
                    continue; // not reported: stands still
                }
                let mut pos = known.positions[&id];
                if carried {
                    if let Some(n) = known.next.get(&id) {
                        pos = *n;
                    }
                }
                let mut r = json!({"id": id, "position": {"row": pos.0, "col": pos.1}});
                if self.chance(0.4) {
                    r["window"] = self.window(known.obs_radius);
                }
                if self.chance(0.05) {
                    r["goal"] = self.cell();
                }
                if self.chance(0.05) {
                    r["hold"] = json!(true);
                }
                reports.push(r);
            }
        } else if self.chance(0.1) {
            reports.push(json!({"id": "a0", "position": {"row": 0, "col": 0}}));
        }
        // Mutations that make the step wrong, and a few that do not.
        let mut seq = json!(known.seq + 1);
        let mut mutated = false;
        if self.chance(0.3) {
            mutated = true;
            match self.below(14) {
                0 => reports.push(json!({"id": "nobody", "position": {"row": 0, "col": 0}})),
                1 if !reports.is_empty() => {
                    let r = reports[self.below(reports.len() as u64) as usize].clone();
                    reports.push(r);
                }
                2 if !reports.is_empty() => {
                    let k = self.below(reports.len() as u64) as usize;
                    let col = reports[k]["position"]["col"].as_u64().unwrap_or(0);
                    reports[k]["position"]["col"] = json!(col + 2);
                }
                3 if !reports.is_empty() => {
                    let k = self.below(reports.len() as u64) as usize;
                    reports[k]["position"] = self.cell();
                }
                4 if reports.len() >= 2 => {
                    let p = reports[0]["position"].clone();
                    reports[1]["position"] = p;
                }
                5 => seq = json!(known.seq),
                6 => seq = json!(0),
                7 => seq = json!(known.seq + 2),
                8 => seq = json!(u64::MAX),
                9 => seq = self.edge_number(known.seq + 1),
                10 if !reports.is_empty() => {
                    let k = self.below(reports.len() as u64) as usize;
                    reports[k]["id"] = json!(self.agent_id(k));
                }
                11 if !reports.is_empty() => {
                    let k = self.below(reports.len() as u64) as usize;
                    reports[k]["mood"] = json!("fine");
                }
                _ => mutated = false,
            }
        }
        // Where the reports (as mutated) put each robot.
        for r in &reports {
            let p = &r["position"];
            if let (Some(id), Some(row), Some(col)) =
                (r["id"].as_str(), p["row"].as_u64(), p["col"].as_u64())
            {
                moved.insert(id.to_string(), (row, col));
            }
        }
        let mut body = json!({"seq": seq, "agents": reports});
        if self.chance(0.15) {
            let n = 1 + self.below(4);
            let cells: Vec<Value> = (0..n)
                .map(|_| {
                    let mut c = self.cell();
                    if let Some(o) = c.as_object_mut() {
                        o.insert("blocked".into(), json!(self.chance(0.5)));
                    }
                    c
                })
                .collect();
            body["cells"] = json!(cells);
        }
        let mut bytes = serde_json::to_vec(&body).unwrap();
        if edit && self.chance(0.5) {
            bytes = self.edit_bytes(bytes);
            mutated = true;
        }
        let sent_seq = seq.as_u64();
        let uri = format!("/v1/sessions/{}/step", known.id);
        let a = self.send("step", Method::POST, &uri, Some(bytes), &[])?;
        if a.status != 200 {
            if !mutated && !known.simulated && a.status != 422 {
                // A right step may be refused only for what it reports (a robot that did
                // not move into a cell another stayed in, a window against the map).
                return Err(format!("a step as answered was refused {}", a.status));
            }
            known.next.clear();
            return self.unchanged(known, "step");
        }
        let res: api::StepResponse = decode(&a, "step")?;
        if Some(res.seq) != sent_seq {
            return Err(format!("step {sent_seq:?} was answered as seq {}", res.seq));
        }
        if sent_seq == Some(known.seq) {
            // A retry: the held answer, nothing stepped.
            return Ok(());
        }
        let mut into = HashSet::new();
        for act in &res.actions {
            let (r, c) = (act.next.row as u64, act.next.col as u64);
            if r >= known.height || c >= known.width {
                return Err(format!("{} is sent off the map to ({r}, {c})", act.id));
            }
            if !known.positions.contains_key(&act.id) {
                return Err(format!("an action for an unknown agent {}", act.id));
            }
            if known.shield && !into.insert((r, c)) {
                return Err(format!("two robots are sent into ({r}, {c})"));
            }
        }
        let next = res
            .actions
            .iter()
            .map(|a| (a.id.clone(), (a.next.row as u64, a.next.col as u64)))
            .collect();
        self.refresh(known)?;
        known.next = next;
        if !known.simulated {
            for (id, pos) in moved {
                if known.positions.get(&id) != Some(&pos) {
                    return Err(format!(
                        "{id} reported {pos:?} and is at {:?}",
                        known.positions.get(&id)
                    ));
                }
            }
        }
        Ok(())
    }

    fn add_agents(&mut self, known: &mut Known) -> Result<(), String> {
        self.dims = (known.height, known.width);
        self.free = None;
        let first = known.positions.len();
        let agents = self.agents(first);
        let uri = format!("/v1/sessions/{}/agents", known.id);
        let a = self.post("add_agents", &uri, &json!({"agents": agents}))?;
        if a.status == 200 {
            decode::<api::ChangeAck>(&a, "add_agents")?;
            known.next.clear();
            self.refresh(known)?;
            return Ok(());
        }
        self.unchanged(known, "fleet change")
    }

    /// An agent id for a path: one of the session's, or an unknown or odd one
    /// (percent-encoded).
    fn path_agent(&mut self, known: &Known) -> String {
        let ids: Vec<String> = known.positions.keys().cloned().collect();
        if !ids.is_empty() && self.chance(0.8) {
            return self.pick(&ids);
        }
        self.pick(&[
            "nobody".to_string(),
            "%20".into(),
            "%F0%9F%A4%96".into(),
            "x".repeat(300),
            "a%2Fb".into(),
            "%00".into(),
        ])
    }

    fn remove_agent(&mut self, known: &mut Known) -> Result<(), String> {
        let agent = self.path_agent(known);
        let uri = format!("/v1/sessions/{}/agents/{agent}", known.id);
        let a = self.send("remove_agent", Method::DELETE, &uri, None, &[])?;
        if a.status == 200 {
            decode::<api::ChangeAck>(&a, "remove_agent")?;
            known.next.clear();
            self.refresh(known)?;
            return Ok(());
        }
        self.unchanged(known, "removal")
    }

    fn set_goal(&mut self, known: &mut Known) -> Result<(), String> {
        self.dims = (known.height, known.width);
        self.free = None;
        let agent = self.path_agent(known);
        let uri = format!("/v1/sessions/{}/agents/{agent}/goal", known.id);
        let goal = self.cell();
        let a = self.put("set_goal", &uri, &json!({"goal": goal}))?;
        if a.status == 200 {
            decode::<api::ChangeAck>(&a, "set_goal")?;
            self.refresh(known)?;
            return Ok(());
        }
        self.unchanged(known, "goal")
    }

    fn update_cells(&mut self, known: &mut Known) -> Result<(), String> {
        self.dims = (known.height, known.width);
        self.free = None;
        let n = match self.chance(0.05) {
            true => 5000,
            false => self.below(6),
        };
        let cells: Vec<Value> = (0..n)
            .map(|_| {
                let mut c = self.cell();
                if let Some(o) = c.as_object_mut() {
                    o.insert("blocked".into(), json!(self.chance(0.5)));
                }
                c
            })
            .collect();
        let uri = format!("/v1/sessions/{}/cells", known.id);
        let a = self.post("update_cells", &uri, &json!({"cells": cells}))?;
        if a.status == 200 {
            decode::<api::ChangeAck>(&a, "update_cells")?;
            self.refresh(known)?;
            return Ok(());
        }
        self.unchanged(known, "cell change")
    }

    fn clock(&mut self, known: &mut Known) -> Result<(), String> {
        let mut body = json!({"running": self.chance(0.5)});
        if self.chance(0.5) {
            body["interval_ms"] = self.pick(&[
                json!(9),
                json!(10),
                json!(100),
                json!(60000),
                json!(60001),
                json!(-1),
            ]);
        }
        let uri = format!("/v1/sessions/{}/clock", known.id);
        let a = self.put("clock", &uri, &body)?;
        if a.status == 200 {
            decode::<api::Clock>(&a, "clock")?;
        }
        self.refresh(known)?;
        Ok(())
    }
}

fn decode<T: serde::de::DeserializeOwned>(a: &Answer, op: &str) -> Result<T, String> {
    if a.content_type.as_deref() != Some("application/json") {
        return Err(format!("{op}: a {} of type {:?}", a.status, a.content_type));
    }
    let v = a.json.clone().ok_or("not JSON")?;
    serde_json::from_value(v).map_err(|e| {
        format!(
            "{op}: the {} answer does not decode: {e}: {}",
            a.status,
            String::from_utf8_lossy(&a.body)
        )
    })
}

/// A session's state as the document promises it: every cell within the map and within
/// the document's bounds, ids unique.
fn check_state(s: &api::SessionState) -> Result<(), String> {
    let (h, w) = (s.session.height as u64, s.session.width as u64);
    if h == 0 || w == 0 || h > MAX_COORD + 1 || w > MAX_COORD + 1 {
        return Err(format!("a session of {h} x {w} cells"));
    }
    let mut ids = HashSet::new();
    for a in &s.agents {
        if !ids.insert(&a.id) {
            return Err(format!("agent {} twice", a.id));
        }
        for p in std::iter::once(&a.position)
            .chain(std::iter::once(&a.goal))
            .chain(&a.path)
        {
            if p.row as u64 >= h || p.col as u64 >= w {
                return Err(format!("agent {} has a cell off the map: {p:?}", a.id));
            }
        }
    }
    if s.session.agents as usize != s.agents.len() {
        return Err(format!(
            "the summary counts {} agents, the state lists {}",
            s.session.agents,
            s.agents.len()
        ));
    }
    Ok(())
}
