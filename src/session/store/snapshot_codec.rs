//! How a session snapshot becomes bytes in the store, and how the snapshots of earlier
//! versions are read back.
//!
//! Snapshots are bincode, which has no field names: a struct that gains a field cannot
//! read what was written before it. So a snapshot starts with a tag naming its layout
//! ([`TAG`]), the last step's request and answer are kept as JSON (the wire's own
//! encoding, which takes new optional fields). Every earlier layout is still read:
//! version 2 (no tag, until the step budget added `budget` to a step's answer) and
//! version 3 (`chs-ss03`, until the never-stuck fallback added its count of driven
//! agent-steps) and version 4 (`chs-ss04`, until robots that turn added their headings).
//!
//! The upgrade rule: a change to any type a snapshot holds (the engine's state included)
//! gets a new tag; the struct of the layout it replaces moves here, whole, with a `From`
//! into today's snapshot and a test that bytes written in it still restore. Each layout
//! has golden bytes in `tests/fixtures/snapshots/` (one fixed session, its timings
//! zeroed): they must decode and restore, and today's layout must still encode to its
//! file exactly, so a changed type fails that test until it has its tag. Only a new
//! layout writes its file (`CHS_BLESS=1 cargo test --lib every_layout_has_golden`); the
//! files of earlier layouts are never written again.

use crate::hybrid::{Decision, HybridState};
use crate::session::protocol::{json, Counters, SessionSnapshot, WorldState};
use chs_api as api;

/// The start of a snapshot written in the current layout.
const TAG: &[u8; 8] = b"chs-ss05";
/// The start of a snapshot of version 4.
const TAG_V4: &[u8; 8] = b"chs-ss04";
/// The start of a snapshot of version 3.
const TAG_V3: &[u8; 8] = b"chs-ss03";

/// Why a session snapshot cannot become bytes, or its bytes a snapshot again.
#[derive(Debug, thiserror::Error)]
pub enum SnapshotCodecError {
    /// bincode cannot write the state: a type of the snapshot it has no encoding for, a
    /// bug of this build (see the upgrade rule above), not of the session.
    #[error("{0}")]
    Encode(#[source] bincode::Error),
    /// The bytes do not read as a snapshot of `layout` (the current one, [`LAYOUT`], or the
    /// earlier one their tag, or its absence, names): truncated, or written by a build
    /// whose layout this one does not know (its tag should then be added here).
    #[error("{source}{}", layout_note(*.layout))]
    Decode {
        layout: u8,
        #[source]
        source: bincode::Error,
    },
}

/// The layout of [`TAG`].
const LAYOUT: u8 = 5;

/// What a decode error adds about the layout it tried: nothing for the current one.
fn layout_note(layout: u8) -> String {
    if layout == LAYOUT {
        String::new()
    } else {
        format!(" (read as a snapshot of layout {layout})")
    }
}

impl SessionSnapshot {
    /// The bytes the store keeps.
    pub fn encode(&self) -> Result<Vec<u8>, SnapshotCodecError> {
        let mut out = TAG.to_vec();
        bincode::serialize_into(&mut out, self).map_err(SnapshotCodecError::Encode)?;
        Ok(out)
    }

    /// Reads back [`SessionSnapshot::encode`]'s bytes, or a snapshot of the earlier layout.
    pub fn decode(bytes: &[u8]) -> Result<Self, SnapshotCodecError> {
        let tried = |layout| move |source| SnapshotCodecError::Decode { layout, source };
        if let Some(rest) = bytes.strip_prefix(TAG) {
            return bincode::deserialize(rest).map_err(tried(LAYOUT));
        }
        if let Some(rest) = bytes.strip_prefix(TAG_V4) {
            return bincode::deserialize::<V4>(rest)
                .map(SessionSnapshot::from)
                .map_err(tried(4));
        }
        if let Some(rest) = bytes.strip_prefix(TAG_V3) {
            return bincode::deserialize::<V3>(rest)
                .map(SessionSnapshot::from)
                .map_err(tried(3));
        }
        bincode::deserialize::<V2>(bytes)
            .map(SessionSnapshot::from)
            .map_err(tried(2))
    }
}

/// A step's answer as version 2 stored it (before `budget`).
#[derive(serde::Deserialize)]
#[cfg_attr(test, derive(serde::Serialize))]
struct StepResponseV2 {
    seq: u64,
    step: u32,
    map_version: u64,
    actions: Vec<AgentActionV2>,
    arrived: Vec<String>,
    done: bool,
}

/// An agent's action as version 2 stored it in bincode (before `heading`).
#[derive(serde::Deserialize)]
#[cfg_attr(test, derive(serde::Serialize))]
struct AgentActionV2 {
    id: String,
    action: u8,
    action_name: String,
    next: api::Pos,
    mode: api::Mode,
    reason: api::Reason,
    shielded: bool,
    after: Vec<String>,
}

impl From<AgentActionV2> for api::AgentAction {
    fn from(a: AgentActionV2) -> api::AgentAction {
        api::AgentAction {
            id: a.id,
            action: a.action,
            action_name: a.action_name,
            heading: None,
            next: a.next,
            mode: a.mode,
            reason: a.reason,
            shielded: a.shielded,
            after: a.after,
        }
    }
}

/// A step's request as version 2 stored it in bincode (before a report's `heading`).
#[derive(serde::Deserialize)]
#[cfg_attr(test, derive(serde::Serialize))]
struct StepRequestV2 {
    seq: u64,
    agents: Vec<AgentReportV2>,
    cells: Vec<api::CellUpdate>,
}

/// An agent's report as version 2 stored it in bincode.
#[derive(serde::Deserialize)]
#[cfg_attr(test, derive(serde::Serialize))]
struct AgentReportV2 {
    id: String,
    position: api::Pos,
    window: Option<Vec<String>>,
    goal: Option<api::Pos>,
    hold: bool,
}

impl From<StepRequestV2> for api::StepRequest {
    fn from(r: StepRequestV2) -> api::StepRequest {
        api::StepRequest {
            seq: r.seq,
            agents: r
                .agents
                .into_iter()
                .map(|a| api::AgentReport {
                    id: a.id,
                    position: a.position,
                    window: a.window,
                    goal: a.goal,
                    hold: a.hold,
                    heading: None,
                })
                .collect(),
            cells: r.cells,
        }
    }
}

/// A snapshot as version 2 stored it: the last step in bincode, no budget counters.
#[derive(serde::Deserialize)]
#[cfg_attr(test, derive(serde::Serialize))]
struct V2 {
    world: WorldState,
    hybrid: HybridState,
    ids: Vec<String>,
    last: Option<(u64, StepRequestV2, StepResponseV2)>,
    decisions: Vec<Option<Decision>>,
    counters: Counters,
    running: bool,
    interval_ms: u64,
    recent: Vec<(u64, u64, String)>,
}

/// A snapshot as version 3 stored it: no count of the fallback's agent-steps.
#[derive(serde::Deserialize)]
#[cfg_attr(test, derive(serde::Serialize))]
struct V3 {
    world: WorldState,
    hybrid: HybridState,
    ids: Vec<String>,
    last: Option<(u64, String, String)>,
    decisions: Vec<Option<Decision>>,
    counters: Counters,
    running: bool,
    interval_ms: u64,
    recent: Vec<(u64, u64, String)>,
    fallbacks: crate::fleet::Fallbacks,
}

/// A snapshot as version 4 stored it: no headings (every session's robots moved on the
/// grid).
#[derive(serde::Deserialize)]
#[cfg_attr(test, derive(serde::Serialize))]
struct V4 {
    world: WorldState,
    hybrid: HybridState,
    ids: Vec<String>,
    last: Option<(u64, String, String)>,
    decisions: Vec<Option<Decision>>,
    counters: Counters,
    running: bool,
    interval_ms: u64,
    recent: Vec<(u64, u64, String)>,
    fallbacks: crate::fleet::Fallbacks,
    stall_steps: u64,
}

impl From<V4> for SessionSnapshot {
    fn from(v: V4) -> SessionSnapshot {
        SessionSnapshot {
            world: v.world,
            hybrid: v.hybrid,
            ids: v.ids,
            last: v.last,
            decisions: v.decisions,
            counters: v.counters,
            running: v.running,
            interval_ms: v.interval_ms,
            recent: v.recent,
            fallbacks: v.fallbacks,
            stall_steps: v.stall_steps,
            headings: Vec::new(),
        }
    }
}

impl From<V3> for SessionSnapshot {
    fn from(v: V3) -> SessionSnapshot {
        SessionSnapshot {
            world: v.world,
            hybrid: v.hybrid,
            ids: v.ids,
            last: v.last,
            decisions: v.decisions,
            counters: v.counters,
            running: v.running,
            interval_ms: v.interval_ms,
            recent: v.recent,
            fallbacks: v.fallbacks,
            stall_steps: 0,
            headings: Vec::new(),
        }
    }
}

impl From<V2> for SessionSnapshot {
    fn from(v: V2) -> SessionSnapshot {
        SessionSnapshot {
            world: v.world,
            hybrid: v.hybrid,
            ids: v.ids,
            last: v.last.map(|(seq, request, r)| {
                let request = api::StepRequest::from(request);
                let response = api::StepResponse {
                    seq: r.seq,
                    step: r.step,
                    map_version: r.map_version,
                    actions: r.actions.into_iter().map(Into::into).collect(),
                    arrived: r.arrived,
                    done: r.done,
                    budget: None,
                };
                (seq, json(&request), json(&response))
            }),
            decisions: v.decisions,
            counters: v.counters,
            running: v.running,
            interval_ms: v.interval_ms,
            recent: v.recent,
            fallbacks: Default::default(),
            stall_steps: 0,
            headings: Vec::new(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::session::protocol::Session;
    use std::sync::Arc;

    /// A session with a last step: two robots on an open floor, stepped twice.
    fn stepped() -> (Session, api::CreateSession) {
        let req: api::CreateSession = serde_json::from_value(serde_json::json!({
            "map": {"kind": "rows", "rows": ["......", "......", "......"]},
            "agents": [
                {"id": "a", "start": {"row": 0, "col": 0}, "goal": {"row": 2, "col": 5}},
                {"id": "b", "start": {"row": 2, "col": 0}, "goal": {"row": 0, "col": 5}}]}))
        .unwrap();
        let net: Arc<dyn crate::learned::PolicyNet> =
            Arc::new(crate::learned::FixedNet::shipped_shape());
        let limits = api::limits::Limits::default();
        let mut s = Session::create(req.clone(), net, &limits, None).unwrap();
        for seq in 1..=2 {
            let step: api::StepRequest = serde_json::from_value(serde_json::json!({
                "seq": seq, "agents": []}))
            .unwrap();
            s.step(step).unwrap();
        }
        (s, req)
    }

    fn restored(req: api::CreateSession, like: &Session, bytes: &[u8]) -> Session {
        let net: Arc<dyn crate::learned::PolicyNet> =
            Arc::new(crate::learned::FixedNet::shipped_shape());
        let limits = api::limits::Limits::default();
        let mut s = Session::create_as(req, net, &limits, None, like.id, like.created_at).unwrap();
        s.restore(SessionSnapshot::decode(bytes).unwrap()).unwrap();
        s
    }

    /// `now` as layout 4 held it (without headings).
    fn as_v4(now: SessionSnapshot) -> V4 {
        V4 {
            world: now.world,
            hybrid: now.hybrid,
            ids: now.ids,
            last: now.last,
            decisions: now.decisions,
            counters: now.counters,
            running: now.running,
            interval_ms: now.interval_ms,
            recent: now.recent,
            fallbacks: now.fallbacks,
            stall_steps: now.stall_steps,
        }
    }

    /// `now` as layout 3 held it (without the fallback's count).
    fn as_v3(now: SessionSnapshot) -> V3 {
        V3 {
            world: now.world,
            hybrid: now.hybrid,
            ids: now.ids,
            last: now.last,
            decisions: now.decisions,
            counters: now.counters,
            running: now.running,
            interval_ms: now.interval_ms,
            recent: now.recent,
            fallbacks: now.fallbacks,
        }
    }

    /// `now` as version 2 held it: the last step in bincode, no budget counters.
    fn as_v2(now: SessionSnapshot) -> V2 {
        let (seq, request, response) = now.last.clone().unwrap();
        let r: api::StepResponse = serde_json::from_str(&response).unwrap();
        V2 {
            world: now.world,
            hybrid: now.hybrid,
            ids: now.ids,
            last: Some((
                seq,
                {
                    let q: api::StepRequest = serde_json::from_str(&request).unwrap();
                    StepRequestV2 {
                        seq: q.seq,
                        agents: q
                            .agents
                            .into_iter()
                            .map(|a| AgentReportV2 {
                                id: a.id,
                                position: a.position,
                                window: a.window,
                                goal: a.goal,
                                hold: a.hold,
                            })
                            .collect(),
                        cells: q.cells,
                    }
                },
                StepResponseV2 {
                    seq: r.seq,
                    step: r.step,
                    map_version: r.map_version,
                    actions: r
                        .actions
                        .into_iter()
                        .map(|a| AgentActionV2 {
                            id: a.id,
                            action: a.action,
                            action_name: a.action_name,
                            next: a.next,
                            mode: a.mode,
                            reason: a.reason,
                            shielded: a.shielded,
                            after: a.after,
                        })
                        .collect(),
                    arrived: r.arrived,
                    done: r.done,
                },
            )),
            decisions: now.decisions,
            counters: now.counters,
            running: now.running,
            interval_ms: now.interval_ms,
            recent: now.recent,
        }
    }

    #[test]
    fn snapshots_of_every_earlier_layout_are_read_back() {
        let (s, req) = stepped();
        // The same state as version 2 wrote it: no tag, the last step in bincode.
        let old = as_v2(s.snapshot_state());
        let bytes = bincode::serialize(&old).unwrap();
        let back = restored(req.clone(), &s, &bytes);
        assert_eq!(s.state().session, back.state().session);
        assert_eq!(back.seq(), 2);
        // Layout 3: its tag, then the snapshot without the fallback's count.
        let v3 = as_v3(s.snapshot_state());
        let mut bytes = TAG_V3.to_vec();
        bincode::serialize_into(&mut bytes, &v3).unwrap();
        let back = restored(req.clone(), &s, &bytes);
        assert_eq!(s.state().session, back.state().session);
        assert_eq!(back.seq(), 2);
        // Layout 4: its tag, then the snapshot without headings.
        let v4 = as_v4(s.snapshot_state());
        let mut bytes = TAG_V4.to_vec();
        bincode::serialize_into(&mut bytes, &v4).unwrap();
        let back = restored(req.clone(), &s, &bytes);
        assert_eq!(s.state().session, back.state().session);
        assert_eq!(back.seq(), 2);
        // And the current layout, tag first.
        let bytes = s.snapshot_state().encode().unwrap();
        assert!(bytes.starts_with(TAG));
        let back = restored(req, &s, &bytes);
        assert_eq!(s.state().session, back.state().session);
        // Bytes of neither layout are refused with a reason, not a panic.
        // Bytes of no tag are read as layout 2, and the reason says so.
        let Err(e) = SessionSnapshot::decode(b"not a snapshot") else {
            panic!("no tag decoded")
        };
        assert!(matches!(e, SnapshotCodecError::Decode { layout: 2, .. }));
        assert!(
            e.to_string().ends_with(" (read as a snapshot of layout 2)"),
            "{e}"
        );
        let mut cut = s.snapshot_state().encode().unwrap();
        cut.truncate(cut.len() / 2);
        let Err(e) = SessionSnapshot::decode(&cut) else {
            panic!("half a snapshot decoded")
        };
        assert!(matches!(
            e,
            SnapshotCodecError::Decode { layout: LAYOUT, .. }
        ));
        assert!(!e.to_string().contains("layout"), "{e}");
    }

    /// The state of [`stepped`] with what depends on the clock zeroed (the controller's
    /// and the session's timings), so that its bytes are the same at every run.
    fn fixed_state() -> (SessionSnapshot, Session, api::CreateSession) {
        let (s, req) = stepped();
        let mut now = s.snapshot_state();
        let st = &mut now.hybrid.stats;
        (
            st.fuse_ms,
            st.plan_ms,
            st.keys_ms,
            st.policy_ms,
            st.infer_ms,
            st.shield_ms,
        ) = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
        // The session's step times too (its fields are the protocol's own: through serde).
        let mut c = serde_json::to_value(now.counters).unwrap();
        c["step_ms_sum"] = 0.0.into();
        c["step_ms_max"] = 0.0.into();
        now.counters = serde_json::from_value(c).unwrap();
        (now, s, req)
    }

    /// Where each layout's golden bytes are kept.
    fn golden(name: &str) -> std::path::PathBuf {
        std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("tests/fixtures/snapshots")
            .join(name)
    }

    /// Compares `bytes` with the committed golden file `name` (`CHS_BLESS=1` writes it:
    /// only when a new layout gets its tag, per the upgrade rule in this file's header).
    fn check_golden(name: &str, bytes: &[u8]) {
        let path = golden(name);
        if std::env::var("CHS_BLESS").as_deref() == Ok("1") {
            std::fs::create_dir_all(path.parent().unwrap()).unwrap();
            std::fs::write(&path, bytes).unwrap();
        }
        let kept = std::fs::read(&path).unwrap_or_else(|e| {
            panic!(
                "{}: {e} (a new layout writes it with CHS_BLESS=1)",
                path.display()
            )
        });
        assert!(
            kept == bytes,
            "{name}: today's encoding of the fixed state differs from the committed bytes: a \
             type a snapshot holds changed, so the layout needs a new tag (see the upgrade \
             rule at the top of this file)"
        );
    }

    /// Golden bytes: the committed bytes of every layout decode and restore the fixed
    /// session, and today's layout still encodes it to exactly its committed bytes (a
    /// change to any type a snapshot holds fails here until it gets a new tag).
    #[test]
    fn every_layout_has_golden_bytes_that_still_decode() {
        let (now, s, req) = fixed_state();
        check_golden("chs-ss05.bin", &now.encode().unwrap());
        let v4 = as_v4(fixed_state().0);
        let mut b4 = TAG_V4.to_vec();
        bincode::serialize_into(&mut b4, &v4).unwrap();
        check_golden("chs-ss04.bin", &b4);
        let v3 = as_v3(fixed_state().0);
        let mut b3 = TAG_V3.to_vec();
        bincode::serialize_into(&mut b3, &v3).unwrap();
        check_golden("chs-ss03.bin", &b3);
        let v2 = as_v2(fixed_state().0);
        check_golden("layout-2.bin", &bincode::serialize(&v2).unwrap());
        for name in [
            "chs-ss05.bin",
            "chs-ss04.bin",
            "chs-ss03.bin",
            "layout-2.bin",
        ] {
            let bytes = std::fs::read(golden(name)).unwrap_or_else(|e| panic!("{name}: {e}"));
            let back = restored(req.clone(), &s, &bytes);
            assert_eq!(back.seq(), 2, "{name}");
            assert_eq!(s.state().session, back.state().session, "{name}");
        }
    }
}
