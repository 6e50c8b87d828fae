//! Fuzzing the map parsers and the request decoders with proptest: inputs are the
//! committed corpus (`tests/corpus/`, plus every request example of `api/examples/`)
//! mutated by random byte edits, and arbitrary bytes. Nothing may panic; every failure
//! must be an error value. Requests that decode are also run through session creation
//! and a step (small limits), which must refuse or succeed, never panic.
//!
//! `PROPTEST_CASES=20000 cargo test --release --test fuzz` for a longer run.

mod common;

use chs::http::error::decode;
use chs_api as api;
use proptest::prelude::*;
use std::path::Path;
use std::sync::OnceLock;

fn corpus(dir: &str) -> Vec<Vec<u8>> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut out = Vec::new();
    let mut files: Vec<_> = std::fs::read_dir(root.join(dir))
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    files.sort();
    for p in files {
        if p.is_file() {
            out.push(std::fs::read(&p).unwrap());
        }
    }
    out
}

fn request_corpus() -> &'static Vec<Vec<u8>> {
    static C: OnceLock<Vec<Vec<u8>>> = OnceLock::new();
    C.get_or_init(|| {
        let mut c = corpus("tests/corpus/requests");
        for ex in corpus("api/examples") {
            let v: serde_json::Value = serde_json::from_slice(&ex).unwrap();
            if let Some(b) = v.get("body") {
                c.push(serde_json::to_vec(b).unwrap());
            }
        }
        for ex in corpus("api/examples/ws") {
            let v: serde_json::Value = serde_json::from_slice(&ex).unwrap();
            c.push(serde_json::to_vec(&v["message"]).unwrap());
        }
        c
    })
}

fn map_corpus() -> &'static Vec<Vec<u8>> {
    static C: OnceLock<Vec<Vec<u8>>> = OnceLock::new();
    C.get_or_init(|| corpus("tests/corpus/maps"))
}

#[derive(Debug, Clone)]
enum Edit {
    Flip(usize, u8),
    Insert(usize, u8),
    Delete(usize),
    Truncate(usize),
    Splice(usize, usize),
}

fn edits() -> impl Strategy<Value = Vec<Edit>> {
    let one = prop_oneof![
        (any::<usize>(), any::<u8>()).prop_map(|(i, b)| Edit::Flip(i, b)),
        (
            any::<usize>(),
            prop::sample::select(b"{}[]\",:.#@0123456789-e\n \\".to_vec())
        )
            .prop_map(|(i, b)| Edit::Insert(i, b)),
        any::<usize>().prop_map(Edit::Delete),
        any::<usize>().prop_map(Edit::Truncate),
        (any::<usize>(), any::<usize>()).prop_map(|(a, b)| Edit::Splice(a, b)),
    ];
    prop::collection::vec(one, 0..8)
}

fn mutate(mut v: Vec<u8>, edits: &[Edit]) -> Vec<u8> {
    for e in edits {
        let n = v.len().max(1);
        match *e {
            Edit::Flip(i, b) if !v.is_empty() => v[i % n] ^= b,
            Edit::Insert(i, b) => v.insert(i % (v.len() + 1), b),
            Edit::Delete(i) if !v.is_empty() => {
                v.remove(i % n);
            }
            Edit::Truncate(i) => v.truncate(i % (v.len() + 1)),
            Edit::Splice(a, b) if !v.is_empty() => {
                // Duplicate a slice: repeated fields, nested structures.
                let (a, b) = (a % n, b % n);
                let (lo, hi) = (a.min(b), a.max(b));
                let piece = v[lo..hi].to_vec();
                v.splice(hi..hi, piece);
            }
            _ => {}
        }
    }
    v
}

fn small_limits() -> api::limits::Limits {
    api::limits::Limits {
        max_cells: 4096,
        max_agents: 64,
        ..Default::default()
    }
}

/// A replacement for one leaf: mostly of the leaf's own type (so that decoding goes on to
/// the semantic checks), sometimes anything.
#[derive(Clone, Debug)]
struct Leaf {
    wild: bool,
    number: serde_json::Value,
    text: serde_json::Value,
    other: serde_json::Value,
}

impl Leaf {
    fn for_leaf(&self, old: &serde_json::Value) -> serde_json::Value {
        match old {
            _ if self.wild => self.other.clone(),
            serde_json::Value::Number(_) => self.number.clone(),
            serde_json::Value::String(_) => self.text.clone(),
            serde_json::Value::Bool(b) => serde_json::Value::Bool(!b),
            _ => self.other.clone(),
        }
    }
}

fn leaf() -> impl Strategy<Value = Leaf> {
    use serde_json::json;
    let number = prop_oneof![
        (0u64..64).prop_map(|n| json!(n)),
        (0u64..5000).prop_map(|n| json!(n)),
        any::<u64>().prop_map(|n| json!(n)),
        any::<i64>().prop_map(|n| json!(n)),
        Just(json!(4294967296u64)),
        Just(json!(-1)),
        Just(json!(0.5)),
    ];
    let text = prop_oneof![
        "[.#@?]{0,12}".prop_map(|s| json!(s)),
        "[a-z0-9:_-]{0,8}".prop_map(|s| json!(s)),
        Just(json!("x".repeat(70))),
        Just(json!("")),
        Just(json!("\u{1F916}\u{0}")),
    ];
    let other = prop_oneof![
        Just(json!(null)),
        Just(json!([])),
        Just(json!({})),
        Just(json!(true))
    ];
    (prop::bool::weighted(0.1), number, text, other).prop_map(|(wild, number, text, other)| Leaf {
        wild,
        number,
        text,
        other,
    })
}

fn count_leaves(v: &serde_json::Value) -> usize {
    match v {
        serde_json::Value::Array(a) => a.iter().map(count_leaves).sum(),
        serde_json::Value::Object(o) => o.values().map(count_leaves).sum(),
        _ => 1,
    }
}

/// Replaces leaf number `i` (depth first); returns how many leaves it passed.
fn replace_leaf(v: &mut serde_json::Value, i: usize, new: &Leaf) -> usize {
    match v {
        serde_json::Value::Array(a) => {
            let mut seen = 0;
            for x in a {
                seen += replace_leaf(x, i.saturating_sub(seen), new);
                if seen > i {
                    break;
                }
            }
            seen
        }
        serde_json::Value::Object(o) => {
            let mut seen = 0;
            for x in o.values_mut() {
                seen += replace_leaf(x, i.saturating_sub(seen), new);
                if seen > i {
                    break;
                }
            }
            seen
        }
        leaf => {
            if i == 0 {
                *leaf = new.for_leaf(leaf);
            }
            1
        }
    }
}

/// Every parser and decoder on one input: errors are fine, panics are not.
fn exercise(bytes: &[u8]) {
    let text = String::from_utf8_lossy(bytes);
    let _ = chs::maps::parse_map(&text);
    let _ = chs::maps::parse_ascii(&text);
    let _ = chs::maps::parse_any(&text);
    let _ = chs::maps::parse_scen(&text, None);
    let _ = decode::<api::StepRequest>(bytes);
    let _ = decode::<api::ClientMessage>(bytes);
    let _ = decode::<api::AddAgents>(bytes);
    let _ = decode::<api::CellUpdates>(bytes);
    let _ = decode::<api::NewGoal>(bytes);
    let _ = decode::<api::Clock>(bytes);
    if let Ok(req) = decode::<api::CreateSession>(bytes) {
        if let Ok(mut s) =
            chs::session::Session::create(req, common::model(), &small_limits(), None)
        {
            let _ = s.tick();
            let _ = s.step(api::StepRequest {
                seq: 1,
                agents: Vec::new(),
                cells: Vec::new(),
            });
            let _ = s.snapshot();
            let _ = s.state();
        }
    }
}

proptest! {
    // 400 cases each by default; PROPTEST_CASES raises it.
    #![proptest_config(ProptestConfig {
        cases: std::env::var("PROPTEST_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(400),
        .. ProptestConfig::default()
    })]

    #[test]
    fn mutated_requests_never_panic(k in any::<usize>(), e in edits()) {
        let c = request_corpus();
        let input = mutate(c[k % c.len()].clone(), &e);
        exercise(&input);
    }

    /// Structure-aware: the seeds' JSON leaves replaced by hostile values (huge, negative,
    /// fractional numbers; long, odd or empty strings; nulls), so that decoding succeeds
    /// more often and the semantic checks of session creation and steps are reached.
    #[test]
    fn mutated_request_values_never_panic(k in any::<usize>(), leaves in prop::collection::vec((any::<usize>(), leaf()), 1..6)) {
        let c = request_corpus();
        let mut v: serde_json::Value = serde_json::from_slice(&c[k % c.len()]).unwrap();
        let count = count_leaves(&v);
        for (i, new) in leaves {
            replace_leaf(&mut v, i % count.max(1), &new);
        }
        exercise(&serde_json::to_vec(&v).unwrap());
    }

    #[test]
    fn mutated_maps_never_panic(k in any::<usize>(), e in edits()) {
        let c = map_corpus();
        let input = mutate(c[k % c.len()].clone(), &e);
        exercise(&input);
    }

    #[test]
    fn arbitrary_bytes_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..512)) {
        exercise(&bytes);
    }
}

#[test]
fn the_corpus_itself_is_accepted_where_it_should_be() {
    // A fuzzer whose seeds are all rejected explores nothing: the seeds must parse.
    for m in map_corpus() {
        let t = String::from_utf8_lossy(m);
        assert!(
            chs::maps::parse_any(&t).is_ok() || chs::maps::parse_scen(&t, None).is_ok(),
            "{t}"
        );
    }
    let ok = request_corpus()
        .iter()
        .filter(|r| {
            decode::<api::CreateSession>(r).is_ok()
                || decode::<api::StepRequest>(r).is_ok()
                || decode::<api::ClientMessage>(r).is_ok()
                || decode::<api::AddAgents>(r).is_ok()
                || decode::<api::CellUpdates>(r).is_ok()
                || decode::<api::NewGoal>(r).is_ok()
                || decode::<api::Clock>(r).is_ok()
        })
        .count();
    assert!(
        ok + 1 >= request_corpus().len(),
        "{ok} of {} seeds decode",
        request_corpus().len()
    );
    // Huge numbers are refused with a field name, not wrapped or truncated.
    let huge = &corpus("tests/corpus/requests")
        .into_iter()
        .find(|r| {
            String::from_utf8_lossy(r).contains("1e+300")
                || String::from_utf8_lossy(r).contains("1e300")
        })
        .expect("the huge-numbers seed");
    let e = decode::<api::StepRequest>(huge).expect_err("refused");
    assert!(e.problem().field.is_some(), "{:?}", e.problem());
}
