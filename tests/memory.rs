//! Memory that does not grow with time: one session whose map keeps changing (a cell flips
//! at every step), stepped 100,000 times with two subscribers attached (one reads every
//! event, one never reads), stays within the bounds `docs/reliability.md` documents: the
//! process's resident memory grows by less than 16 MiB from step 10,000 to the end, and the
//! session's own accounting (knowledge, shared-map log, held results) stays under 4 MiB.
//!
//! `CHS_MEMORY_STEPS` sets the number of steps (100,000 by default). It is the only test of
//! this binary, so the process's memory is the session's.

mod common;

use chs::session::registry::Registry;
use chs_api as api;
use chs_api::limits::Limits;
use serde_json::json;

fn rss_bytes() -> u64 {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<u64>().ok())
        .map_or(0, |kb| kb * 1024)
}

#[test]
fn a_session_flipping_a_cell_every_step_stays_bounded() {
    let steps: u64 = std::env::var("CHS_MEMORY_STEPS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(100_000);
    let r = Registry::new(common::model(), Limits::default());
    // Four robots on a 16 x 16 floor that never move (their controller reports the same
    // positions); cell (15, 15) flips at every step, far from them.
    let robots = [(0, 0), (0, 5), (5, 0), (8, 8)];
    let create: api::CreateSession = serde_json::from_value(json!({
        "map": {"kind": "rows", "rows": vec![".".repeat(16); 16]},
        "agents": robots.iter().enumerate().map(|(i, &(r, c))| json!({
            "id": format!("r{i}"), "start": {"row": r, "col": c}, "goal": {"row": 12, "col": 12 - i}
        })).collect::<Vec<_>>(),
        "config": {"on_target": "nothing"}
    }))
    .unwrap();
    let h = r.create(create, None).unwrap();
    let (mut reader, _) = h.read(|s| s.subscribe_from(None)).unwrap();
    let (_idle, _) = h.read(|s| s.subscribe_from(None)).unwrap();
    let reports: Vec<api::AgentReport> = robots
        .iter()
        .enumerate()
        .map(|(i, &(r, c))| {
            serde_json::from_value(json!({"id": format!("r{i}"), "position": {"row": r, "col": c}}))
                .unwrap()
        })
        .collect();
    let mut base = 0;
    let mut seen = 0u64;
    for seq in 1..=steps {
        let req = api::StepRequest {
            seq,
            agents: reports.clone(),
            cells: vec![serde_json::from_value(
                json!({"row": 15, "col": 15, "blocked": seq % 2 == 1}),
            )
            .unwrap()],
        };
        h.step(Some(req)).unwrap();
        while let Ok(m) = reader.try_recv() {
            // What a socket sends: the event's JSON, made once.
            seen += m.json().len() as u64;
        }
        if seq == steps.min(10_000) {
            base = rss_bytes();
        }
    }
    let (held, version) = h
        .read(|s| (s.held_bytes(), s.state().session.map_version))
        .unwrap();
    let grown = rss_bytes().saturating_sub(base);
    eprintln!(
        "{steps} steps, map version {version}, {seen} bytes of events read: session holds \
         {held} bytes, resident memory grew {grown} bytes after step 10,000"
    );
    assert!(version >= steps, "the cell flipped at every step");
    assert!(held < 4 << 20, "the session holds {held} bytes");
    assert!(grown < 16 << 20, "resident memory grew by {grown} bytes");
}
