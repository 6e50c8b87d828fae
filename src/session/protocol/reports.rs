//! The checks of what an outside controller reports in a step: each robot's position and
//! sensed window. This file exists beside `validate.rs` because these checks read the
//! external world as it stands (last positions, who has finished) and, like those, are
//! pure: a step's reports are checked whole before the world changes at all.

use super::error::{Result, SessionError};
use super::world::External;
use crate::grid::{Action, Cell};
use crate::knowledge::NOT_SENSED;
use chs_api as api;
use std::collections::HashMap;

/// A window cell's byte in `out` of [`parse_window`]: free, blocked, or not sensed.
#[inline]
fn window_cell(ch: char) -> Option<u8> {
    match ch {
        '.' => Some(0),
        '#' | '@' | 'T' => Some(1),
        '?' => Some(NOT_SENSED),
        _ => None,
    }
}

/// Parses one reported window into `out` (one byte a cell).
pub(super) fn parse_window(
    rows: &[String],
    side: usize,
    field: &dyn Fn() -> String,
    id: &str,
    out: &mut [u8],
) -> Result<()> {
    if rows.len() != side {
        return Err(SessionError::agent(
            field(),
            id,
            format!(
                "the window has {} rows; with obs_radius {} it must have {side}",
                rows.len(),
                (side - 1) / 2
            ),
        ));
    }
    for (r, row) in rows.iter().enumerate() {
        // The usual row, `side` ASCII cells of '.', '#', '@', 'T' or '?', byte by byte
        // (128 robots' 9 x 9 windows are 10,368 cells a step); anything else takes the
        // checking path below, which names what is wrong.
        let bytes = row.as_bytes();
        if bytes.len() == side {
            let cells = &mut out[r * side..(r + 1) * side];
            let mut plain = true;
            for (o, &b) in cells.iter_mut().zip(bytes) {
                // A byte past ASCII reads as a Latin-1 character, which no cell is.
                match window_cell(b as char) {
                    Some(v) => *o = v,
                    None => {
                        plain = false;
                        break;
                    }
                }
            }
            if plain {
                continue;
            }
        }
        if row.chars().count() != side {
            return Err(SessionError::agent(
                format!("{}[{r}]", field()),
                id,
                format!(
                    "window row {r} has {} cells; it must have {side}",
                    row.chars().count()
                ),
            ));
        }
        for (c, ch) in row.chars().enumerate() {
            out[r * side + c] = window_cell(ch).ok_or_else(|| {
                SessionError::agent(
                    format!("{}[{r}]", field()),
                    id,
                    format!("window row {r}, column {c}: {ch:?} is not '.', '#' or '?'"),
                )
            })?;
        }
    }
    Ok(())
}

/// An external world after a step's reports: every position, this step's sensing and
/// holds, and the new goals the reports carry (slot and cell, checked by the session).
pub(super) struct Reports {
    pub positions: Vec<Cell>,
    pub windows: Vec<u8>,
    pub held: Vec<bool>,
    /// `(report index, slot, goal)`.
    pub goals: Vec<(usize, usize, Cell)>,
    /// `(slot, heading)` of the robots that report one (`motion: rotate`).
    pub headings: Vec<(usize, api::Heading)>,
}

/// Checks a step's reports against the external world `x` as a whole (each agent reported
/// once, moves of one cell at most, no two agents on a cell) and returns what they say.
/// `index` holds the live agents' slots, `ids` every slot's id.
pub(super) fn check_reports(
    x: &External,
    reports: &[api::AgentReport],
    index: &HashMap<String, usize>,
    ids: &[String],
) -> Result<Reports> {
    let side = x.side();
    let mut next = x.positions.clone();
    let mut windows = x.windows.clone();
    windows.fill(NOT_SENSED);
    let mut seen = vec![false; next.len()];
    let mut held = vec![false; next.len()];
    let mut goals = Vec::new();
    let mut headings = Vec::new();
    for (k, a) in reports.iter().enumerate() {
        // The field's name is only written out for an error (two strings per robot and
        // step otherwise).
        let field = || format!("agents[{k}]");
        let i = *index.get(&a.id).ok_or_else(|| {
            SessionError::agent(
                format!("{}.id", field()),
                &a.id,
                format!("agent {:?} is not in this session", a.id),
            )
        })?;
        if seen[i] {
            return Err(SessionError::agent(
                format!("{}.id", field()),
                &a.id,
                format!("agent {:?} is reported twice", a.id),
            ));
        }
        seen[i] = true;
        let p = check_position(x, a, i, &field)?;
        next[i] = p;
        held[i] = a.hold;
        if let Some(g) = a.goal {
            goals.push((k, i, Cell::from(g)));
        }
        if let Some(h) = a.heading {
            headings.push((i, h));
        }
        if let Some(rows) = &a.window {
            let out = &mut windows[i * side * side..(i + 1) * side * side];
            parse_window(rows, side, &|| format!("{}.window", field()), &a.id, out)?;
        }
    }
    check_distinct(x, &next, ids)?;
    Ok(Reports {
        positions: next,
        windows,
        held,
        goals,
        headings,
    })
}

/// The position agent `a` (slot `i`) reports: on the map, its last cell or next to it, and
/// unmoved when it has finished and gets no new goal.
fn check_position(
    x: &External,
    a: &api::AgentReport,
    i: usize,
    field: &dyn Fn() -> String,
) -> Result<Cell> {
    let dims = x.grid.dims();
    let p = Cell::from(a.position);
    let fail = |detail: String| {
        Err(SessionError::agent(
            format!("{}.position", field()),
            &a.id,
            detail,
        ))
    };
    if !dims.contains(p) {
        return fail(format!(
            "position (row {}, col {}) is outside the {} x {} map",
            p.row, p.col, dims.height, dims.width
        ));
    }
    let last = x.positions[i];
    if Action::between(last, p).is_none() {
        return fail(format!(
            "position (row {}, col {}) is neither the last position (row {}, col {}) \
             nor next to it",
            p.row, p.col, last.row, last.col
        ));
    }
    if !x.active[i] && p != last && a.goal.is_none() {
        return fail(format!(
            "agent {:?} has finished; give it a new goal before it moves",
            a.id
        ));
    }
    Ok(p)
}

/// Refuses two robots on one cell (every robot on the floor takes its cell, arrived ones
/// included).
fn check_distinct(x: &External, next: &[Cell], ids: &[String]) -> Result<()> {
    let mut at: HashMap<Cell, usize> = HashMap::new();
    for (i, &cell) in next.iter().enumerate() {
        if !x.is_physical(i) {
            continue;
        }
        if let Some(j) = at.insert(cell, i) {
            return Err(SessionError::agent(
                "agents",
                &ids[i],
                format!(
                    "agents {:?} and {:?} are both at (row {}, col {})",
                    ids[j], ids[i], cell.row, cell.col
                ),
            ));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grid::Grid;

    /// A 3 x 3 open floor with agents `a` at (0, 0) and `b` at (2, 2), radius 1.
    fn world() -> (External, HashMap<String, usize>, Vec<String>) {
        let mut x = External {
            grid: Grid::from_bool_rows(&[vec![false; 3], vec![false; 3], vec![false; 3]]).unwrap(),
            radius: 1,
            positions: Vec::new(),
            goals: Vec::new(),
            active: Vec::new(),
            removed: Vec::new(),
            arrived: Vec::new(),
            finish: true,
            step: 0,
            windows: Vec::new(),
            occ: Vec::new(),
            held: Vec::new(),
        };
        x.add(Cell::new(0, 0), Cell::new(2, 0));
        x.add(Cell::new(2, 2), Cell::new(0, 2));
        let ids = vec!["a".to_string(), "b".to_string()];
        let index = ids.iter().cloned().zip(0..).collect();
        (x, index, ids)
    }

    fn at(id: &str, row: u32, col: u32, window: Option<&[&str]>) -> api::AgentReport {
        api::AgentReport {
            id: id.into(),
            position: api::Pos::new(row, col),
            window: window.map(|w| w.iter().map(|r| r.to_string()).collect()),
            goal: None,
            hold: false,
            heading: None,
        }
    }

    fn refusal(r: Result<Reports>) -> (String, String) {
        match r.err().expect("refused") {
            SessionError::Invalid {
                field: Some(f),
                agent: Some(a),
                ..
            } => (f, a),
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn reports_say_where_agents_are_and_what_they_sense() {
        let (x, index, ids) = world();
        let window: &[&str] = &["?#.", "...", "..."];
        let r = check_reports(&x, &[at("a", 1, 0, Some(window))], &index, &ids).unwrap();
        assert_eq!(r.positions, vec![Cell::new(1, 0), Cell::new(2, 2)]);
        assert_eq!(&r.windows[..9], &[NOT_SENSED, 1, 0, 0, 0, 0, 0, 0, 0]);
        assert!(
            r.windows[9..].iter().all(|&c| c == NOT_SENSED),
            "b sent no window"
        );
    }

    #[test]
    fn reports_are_refused_naming_field_and_agent() {
        let (mut x, index, ids) = world();
        let check = |x: &External, reports: &[api::AgentReport]| {
            refusal(check_reports(x, reports, &index, &ids))
        };
        let f = |f: &str, a: &str| (f.to_string(), a.to_string());
        assert_eq!(check(&x, &[at("c", 0, 0, None)]), f("agents[0].id", "c"));
        assert_eq!(
            check(&x, &[at("a", 0, 0, None), at("a", 0, 0, None)]),
            f("agents[1].id", "a")
        );
        assert_eq!(
            check(&x, &[at("a", 0, 3, None)]),
            f("agents[0].position", "a")
        );
        assert_eq!(
            check(&x, &[at("a", 1, 1, None)]),
            f("agents[0].position", "a")
        );
        assert_eq!(
            check(&x, &[at("b", 2, 2, Some(&["..."]))]),
            f("agents[0].window", "b")
        );
        assert_eq!(
            check(&x, &[at("b", 2, 2, Some(&["...", "..", "..."]))]),
            f("agents[0].window[1]", "b")
        );
        assert_eq!(
            check(&x, &[at("b", 2, 2, Some(&["...", "..x", "..."]))]),
            f("agents[0].window[1]", "b")
        );
        x.positions[1] = Cell::new(1, 1);
        assert_eq!(
            check(&x, &[at("a", 1, 0, None), at("b", 1, 0, None)]),
            f("agents", "b")
        );
        x.active[0] = false;
        let e = check_reports(&x, &[at("a", 0, 1, None)], &index, &ids)
            .err()
            .unwrap();
        assert_eq!(
            e.to_string(),
            "agent \"a\" has finished; give it a new goal before it moves"
        );
    }

    /// The byte-by-byte path reads what the checking path reads, and every malformed row
    /// (a stray character, a short row, a non-ASCII cell) gets the error naming it.
    #[test]
    fn windows_parse_cell_by_cell_and_name_a_bad_row() {
        let rows = |r: &[&str]| r.iter().map(|s| s.to_string()).collect::<Vec<_>>();
        let field = || "agents[0].window".to_string();
        let mut out = [9u8; 9];
        parse_window(&rows(&[".#?", "@T.", "..."]), 3, &field, "a", &mut out).unwrap();
        assert_eq!(out, [0, 1, NOT_SENSED, 1, 1, 0, 0, 0, 0]);
        let detail = |r: &[&str]| {
            let mut out = [0u8; 9];
            match parse_window(&rows(r), 3, &field, "a", &mut out) {
                Err(SessionError::Invalid {
                    field,
                    agent,
                    detail,
                }) => {
                    assert_eq!(agent.as_deref(), Some("a"));
                    format!("{}: {detail}", field.unwrap_or_default())
                }
                other => panic!("{r:?} was not refused: {other:?}"),
            }
        };
        for (rows, error) in [
            (
                &["...", ".x.", "..."][..],
                "agents[0].window[1]: window row 1, column 1: 'x' is not '.', '#' or '?'",
            ),
            (
                &["...", "..", "..."],
                "agents[0].window[1]: window row 1 has 2 cells; it must have 3",
            ),
            // Three bytes, two cells: the byte length alone does not make a row.
            (
                &["...", "\u{e9}.", "..."],
                "agents[0].window[1]: window row 1 has 2 cells; it must have 3",
            ),
            (
                &["..\u{e9}", "...", "..."],
                "agents[0].window[0]: window row 0, column 2: '\u{e9}' is not '.', '#' or '?'",
            ),
            (
                &["...", "..."],
                "agents[0].window: the window has 2 rows; with obs_radius 1 it must have 3",
            ),
        ] {
            assert_eq!(detail(rows), error);
        }
    }
}
