//! The checks of requests, as pure functions of the request and what they are checked
//! against (a map, the fleet's ids, a world). This file exists so that every refusal a
//! session can give is written once, tested here without a session, and run before
//! anything changes: a refused request leaves the session as it was.

use super::error::{Result, SessionError};
use crate::grid::{Cell, Dims, Grid};
use crate::maps;
use chs_api as api;
use chs_api::limits::Limits;
use std::collections::HashMap;

/// Whether `id` can name an agent: 1 to 64 letters, digits, '-', '_', '.' or ':'.
pub(super) fn valid_id(id: &str) -> bool {
    (1..=64).contains(&id.len())
        && id
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b"-_.:".contains(&b))
}

/// Refuses a value outside `lo..=hi`, naming the field `{prefix}{name}`.
pub(super) fn in_range(prefix: &str, name: &str, v: u64, lo: u64, hi: u64) -> Result<()> {
    if (lo..=hi).contains(&v) {
        return Ok(());
    }
    Err(SessionError::field(
        format!("{prefix}{name}"),
        format!("{name} must be in {lo}..={hi}, got {v}"),
    ))
}

/// Builds the map a request names, within `limits`.
pub fn build_map(src: &api::MapSource, limits: &Limits) -> Result<Grid> {
    let grid = match src {
        api::MapSource::Rows { rows } => grid_of_rows(rows, limits)?,
        api::MapSource::Movingai { text } => {
            // Saturating: recovery sizes a stored session by `u64::MAX` cells, where
            // `max_cells * 2 + 1024` wrapped to 1022 bytes (and overflowed in debug builds).
            if text.len() as u64 > limits.max_cells.saturating_mul(2).saturating_add(1024) {
                return Err(SessionError::limit(
                    "map.text",
                    format!("the map text is larger than {} cells", limits.max_cells),
                ));
            }
            let g = maps::parse_map(text)
                .map_err(|e| SessionError::field("map.text", format!("MovingAI map: {e}")))?;
            check_dims(
                g.dims().height as u64,
                g.dims().width as u64,
                "map.text",
                limits,
            )?;
            g
        }
        api::MapSource::Generate(g) => {
            check_dims(g.height as u64, g.width as u64, "map", limits)?;
            if !(0.0..=0.9).contains(&g.density) {
                return Err(SessionError::field(
                    "map.density",
                    format!("density must be in [0, 0.9], got {}", g.density),
                ));
            }
            let built = match g.generator {
                api::Generator::Random => maps::random_grid(g.height, g.width, g.density, g.seed),
                api::Generator::Maze => maps::maze(g.height, g.width, 2, 1, g.seed),
                api::Generator::Warehouse => maps::warehouse_fitting(g.height, g.width),
            };
            built.map_err(|e| SessionError::field("map", e))?
        }
    };
    Ok(grid)
}

/// Refuses a new map with more than [`maps::MAX_SIDE`] (4096) rows or columns, before
/// it is built: positions are documented below 4096 (`Pos`, `CellUpdate`), and generated
/// maps were already held to it. A 1 x 38,661 row was accepted, and its answers named
/// columns the document rules out. Checked for new sessions only (`Session::create`): a
/// session stored before the bound is recovered whatever its size. A MovingAI text whose
/// header does not read is left to [`build_map`] to refuse.
pub(super) fn check_sides(src: &api::MapSource) -> Result<()> {
    let (h, w, field) = match src {
        api::MapSource::Rows { rows } => (
            rows.len() as u64,
            rows.first().map_or(0, |r| r.chars().count()) as u64,
            "map.rows",
        ),
        api::MapSource::Movingai { text } => match maps::map_header_dims(text) {
            Ok((h, w)) => (h as u64, w as u64, "map.text"),
            Err(_) => return Ok(()),
        },
        api::MapSource::Generate(g) => (g.height as u64, g.width as u64, "map"),
    };
    let max = maps::MAX_SIDE as u64;
    if h > max || w > max {
        return Err(SessionError::field(
            field,
            format!("a map has at most {max} rows and {max} columns; this one is {h} x {w}"),
        ));
    }
    Ok(())
}

/// Refuses a map of no cell, or of more cells than `limits` allow (`field` names it).
fn check_dims(h: u64, w: u64, field: &str, limits: &Limits) -> Result<()> {
    if h == 0 || w == 0 {
        return Err(SessionError::field(
            field,
            "the map must have at least one cell",
        ));
    }
    if h * w > limits.max_cells {
        return Err(SessionError::limit(
            field,
            format!(
                "a {h} x {w} map has {} cells; this server allows at most {}",
                h * w,
                limits.max_cells
            ),
        ));
    }
    Ok(())
}

/// The map of `map.rows`: rows of equal length, `.` (or `G`, `S`) free and `#` (or `@`,
/// `T`, `O`) blocked.
fn grid_of_rows(rows: &[String], limits: &Limits) -> Result<Grid> {
    let w = rows.first().map(|r| r.chars().count()).unwrap_or(0) as u64;
    check_dims(rows.len() as u64, w, "map.rows", limits)?;
    let mut bools = Vec::with_capacity(rows.len());
    for (r, row) in rows.iter().enumerate() {
        if row.chars().count() as u64 != w {
            return Err(SessionError::field(
                format!("map.rows[{r}]"),
                format!("row {r} has {} cells, row 0 has {w}", row.chars().count()),
            ));
        }
        let mut out = Vec::with_capacity(w as usize);
        for (c, ch) in row.chars().enumerate() {
            out.push(match ch {
                '.' | 'G' | 'S' => false,
                '#' | '@' | 'T' | 'O' => true,
                _ => {
                    return Err(SessionError::field(
                        format!("map.rows[{r}]"),
                        format!(
                            "row {r}, column {c}: {ch:?} is not a map cell \
                             (use '.' for free, '#' for blocked)"
                        ),
                    ))
                }
            });
        }
        bools.push(out);
    }
    Grid::from_bool_rows(&bools).map_err(|e| SessionError::field("map.rows", e))
}

/// Refuses a session name longer than 100 characters.
pub(super) fn check_name(name: Option<&str>) -> Result<()> {
    match name {
        Some(n) if n.chars().count() > 100 => Err(SessionError::field(
            "name",
            "the name is longer than 100 characters",
        )),
        _ => Ok(()),
    }
}

/// Checks a session's settings, and those that only one kind of world has.
pub(super) fn check_config(c: &api::SessionConfig, world: api::World) -> Result<()> {
    in_range("config.", "obs_radius", c.obs_radius as u64, 1, 10)?;
    in_range("config.", "crowd_range", c.crowd_range as u64, 1, 10)?;
    in_range("config.", "share_period", c.share_period as u64, 1, 10_000)?;
    if let Some(r) = c.share_range {
        in_range("config.", "share_range", r as u64, 1, 100_000)?;
    }
    if let Some(ms) = c.step_interval_ms {
        in_range("config.", "step_interval_ms", ms, 10, 60_000)?;
        if world == api::World::External {
            return Err(SessionError::field(
                "config.step_interval_ms",
                "only simulated worlds step by themselves",
            ));
        }
    }
    if let Some(ms) = c.step_budget_ms {
        use crate::hybrid::budget::{MAX_BUDGET_MS, MIN_BUDGET_MS};
        if !(MIN_BUDGET_MS..=MAX_BUDGET_MS).contains(&ms) {
            return Err(SessionError::field(
                "config.step_budget_ms",
                format!("step_budget_ms must be in {MIN_BUDGET_MS}..={MAX_BUDGET_MS}, got {ms}"),
            ));
        }
    }
    if world == api::World::Simulated && c.execution.is_some() {
        return Err(SessionError::field(
            "config.execution",
            "execution is how an external controller moves its robots; a simulated world \
             executes by its collision system (config.collision)",
        ));
    }
    if world == api::World::External && c.on_target == api::OnTarget::Restart {
        return Err(SessionError::field(
            "config.on_target",
            "restart draws goals in a simulated world; give external agents new goals with \
             PUT /v1/sessions/{id}/agents/{agent}/goal",
        ));
    }
    Ok(())
}

/// Refuses a cell outside the map or blocked on it, naming the agent and the field.
pub(super) fn free_cell(
    grid: &Grid,
    p: api::Pos,
    what: &str,
    field: &str,
    agent: &str,
) -> Result<()> {
    let c = Cell::from(p);
    if !grid.contains(c) {
        let d = grid.dims();
        return Err(SessionError::agent(
            field,
            agent,
            format!(
                "{what} (row {}, col {}) is outside the {} x {} map",
                p.row, p.col, d.height, d.width
            ),
        ));
    }
    if grid.blocked_at(c) {
        return Err(SessionError::agent(
            field,
            agent,
            format!("{what} (row {}, col {}) is a blocked cell", p.row, p.col),
        ));
    }
    Ok(())
}

/// Checks a new agent against the map and the fleet (`index`: the ids in use, `taken`:
/// cells of active agents).
pub(super) fn check_agent(
    grid: &Grid,
    spec: &api::AgentSpec,
    field: &str,
    index: &HashMap<String, usize>,
    taken: &HashMap<Cell, String>,
) -> Result<()> {
    if !valid_id(&spec.id) {
        return Err(SessionError::field(
            format!("{field}.id"),
            format!(
                "agent id {:?} must be 1 to 64 letters, digits, '-', '_', '.' or ':'",
                spec.id
            ),
        ));
    }
    if index.contains_key(&spec.id) {
        return Err(SessionError::agent(
            format!("{field}.id"),
            &spec.id,
            format!("agent id {:?} is already in the session", spec.id),
        ));
    }
    for (what, p) in [("start", spec.start), ("goal", spec.goal)] {
        free_cell(grid, p, what, &format!("{field}.{what}"), &spec.id)?;
    }
    if let Some(other) = taken.get(&Cell::from(spec.start)) {
        return Err(SessionError::agent(
            format!("{field}.start"),
            &spec.id,
            format!(
                "start (row {}, col {}) is where agent {other:?} stands",
                spec.start.row, spec.start.col
            ),
        ));
    }
    Ok(())
}

/// Refuses cell changes outside the map.
pub(super) fn check_cells(dims: Dims, cells: &[api::CellUpdate], field: &str) -> Result<()> {
    for (k, c) in cells.iter().enumerate() {
        if !dims.contains(Cell::from(c)) {
            return Err(SessionError::field(
                format!("{field}[{k}]"),
                format!(
                    "cell (row {}, col {}) is outside the {} x {} map",
                    c.row, c.col, dims.height, dims.width
                ),
            ));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rows(rows: &[&str]) -> api::MapSource {
        api::MapSource::Rows {
            rows: rows.iter().map(|r| r.to_string()).collect(),
        }
    }

    fn field(r: Result<impl std::fmt::Debug>) -> String {
        match r.unwrap_err() {
            SessionError::Invalid { field, .. } => field.unwrap_or_default(),
            SessionError::Limit { field, .. } => format!("limit:{field}"),
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn ids_are_short_and_plain() {
        assert!(valid_id("robot-7_a.b:c"));
        assert!(!valid_id(""));
        assert!(!valid_id(&"x".repeat(65)));
        assert!(!valid_id("r 1"));
        assert!(check_name(Some(&"n".repeat(100))).is_ok());
        assert_eq!(field(check_name(Some(&"n".repeat(101)))), "name");
    }

    #[test]
    fn maps_are_checked_cell_by_cell_and_against_the_limits() {
        let limits = Limits::default();
        let g = build_map(&rows(&[".#", "S."]), &limits).unwrap();
        assert!(g.blocked_at(Cell::new(0, 1)) && !g.blocked_at(Cell::new(1, 0)));
        let refused = |src: api::MapSource, max_cells| {
            field(build_map(
                &src,
                &Limits {
                    max_cells,
                    ..limits
                },
            ))
        };
        assert_eq!(refused(rows(&["..", "."]), 64), "map.rows[1]");
        assert_eq!(refused(rows(&[".x"]), 64), "map.rows[0]");
        assert_eq!(refused(rows(&[""]), 64), "map.rows");
        assert_eq!(refused(rows(&[".."; 2]), 3), "limit:map.rows");
        let text = api::MapSource::Movingai { text: "no".into() };
        assert_eq!(refused(text, 64), "map.text");
        let mut gen = api::GeneratorSpec {
            generator: api::Generator::Random,
            width: 8,
            height: 8,
            density: 0.95,
            seed: 1,
        };
        assert_eq!(
            refused(api::MapSource::Generate(gen.clone()), 64),
            "map.density"
        );
        gen.density = 0.2;
        assert!(build_map(&api::MapSource::Generate(gen), &limits).is_ok());
    }

    #[test]
    fn a_new_map_has_at_most_4096_rows_and_columns() {
        let wide = rows(&[&".".repeat(4097)]);
        assert_eq!(field(check_sides(&wide)), "map.rows");
        assert!(check_sides(&rows(&[&".".repeat(4096)])).is_ok());
        let tall = api::MapSource::Rows {
            rows: vec![".".into(); 4097],
        };
        assert_eq!(field(check_sides(&tall)), "map.rows");
        let text = format!(
            "type octile\nheight 1\nwidth 5000\nmap\n{}\n",
            ".".repeat(5000)
        );
        let text = api::MapSource::Movingai { text };
        assert_eq!(field(check_sides(&text)), "map.text");
        // Within the cell limit, so only the side bound refuses it; recovery (which does
        // not call check_sides) still builds it.
        assert!(build_map(&text, &Limits::default()).is_ok());
        let lying = api::MapSource::Movingai {
            text: "type octile\nheight 1\nwidth 99999\nmap\n.\n".into(),
        };
        assert!(check_sides(&lying).is_ok(), "left to build_map");
        assert_eq!(field(build_map(&lying, &Limits::default())), "map.text");
    }

    /// Recovery builds a stored session's map with `u64::MAX` cells allowed: the text's
    /// size bound saturates (it wrapped to 1,022 bytes, so that a stored MovingAI session
    /// of a larger text could not be recovered in a release build, and overflowed in a
    /// debug one).
    #[test]
    fn a_map_text_is_built_under_unbounded_limits() {
        let row = ".".repeat(64);
        let text = format!(
            "type octile\nheight 64\nwidth 64\nmap\n{}",
            format!("{row}\n").repeat(64)
        );
        assert!(text.len() > 1022);
        let unbounded = Limits {
            max_cells: u64::MAX,
            max_agents: u64::MAX,
            max_agent_cells: u64::MAX,
            ..Limits::default()
        };
        let g = build_map(&api::MapSource::Movingai { text }, &unbounded).unwrap();
        assert_eq!(g.dims().width, 64);
    }

    #[test]
    fn settings_are_checked_for_their_world() {
        let ok = api::SessionConfig::default();
        assert!(check_config(&ok, api::World::External).is_ok());
        let clocked = api::SessionConfig {
            step_interval_ms: Some(100),
            ..ok.clone()
        };
        assert!(check_config(&clocked, api::World::Simulated).is_ok());
        assert_eq!(
            field(check_config(&clocked, api::World::External)),
            "config.step_interval_ms"
        );
        for bad in [0.0, -1.0, 60_001.0] {
            let budget = api::SessionConfig {
                step_budget_ms: Some(bad),
                ..ok.clone()
            };
            assert_eq!(
                field(check_config(&budget, api::World::External)),
                "config.step_budget_ms"
            );
        }
        let budget = api::SessionConfig {
            step_budget_ms: Some(5.0),
            ..ok.clone()
        };
        assert!(check_config(&budget, api::World::External).is_ok());
        let wide = api::SessionConfig {
            share_range: Some(0),
            ..ok
        };
        let e = check_config(&wide, api::World::Simulated).unwrap_err();
        assert_eq!(e.to_string(), "share_range must be in 1..=100000, got 0");
        assert_eq!(
            field(in_range("", "interval_ms", 9, 10, 60_000)),
            "interval_ms"
        );
    }

    #[test]
    fn agents_and_cells_are_checked_against_map_and_fleet() {
        let grid = build_map(&rows(&["...", ".#."]), &Limits::default()).unwrap();
        let spec = |id: &str, start: (u32, u32), goal: (u32, u32)| api::AgentSpec {
            id: id.into(),
            start: api::Pos::new(start.0, start.1),
            goal: api::Pos::new(goal.0, goal.1),
            heading: None,
        };
        let index: HashMap<String, usize> = [("a".to_string(), 0)].into();
        let taken: HashMap<Cell, String> = [(Cell::new(0, 0), "a".to_string())].into();
        let check = |s: api::AgentSpec| check_agent(&grid, &s, "agents[3]", &index, &taken);
        assert!(check(spec("b", (0, 1), (1, 2))).is_ok());
        assert_eq!(field(check(spec("no id", (0, 1), (1, 2)))), "agents[3].id");
        assert_eq!(field(check(spec("a", (0, 1), (1, 2)))), "agents[3].id");
        assert_eq!(field(check(spec("b", (0, 9), (1, 2)))), "agents[3].start");
        assert_eq!(field(check(spec("b", (0, 1), (1, 1)))), "agents[3].goal");
        let e = check(spec("b", (0, 0), (1, 2))).unwrap_err();
        assert_eq!(
            e.to_string(),
            "start (row 0, col 0) is where agent \"a\" stands"
        );
        let cell = |row, col| api::CellUpdate {
            row,
            col,
            blocked: true,
        };
        assert!(check_cells(grid.dims(), &[cell(1, 2)], "cells").is_ok());
        assert_eq!(
            field(check_cells(grid.dims(), &[cell(1, 2), cell(2, 0)], "cells")),
            "cells[1]"
        );
    }
}
