//! MovingAI benchmark formats: `.map` (`type octile`, `height`, `width`, `map`, rows) and
//! `.scen` (`version 1`, then tab-separated bucket, map, width, height, start x, start y,
//! goal x, goal y, optimal length). In `.scen`, `x` is the column and `y` the row.

use super::ascii::{check_width, parse_row};
use super::error::MapError;
use crate::grid::{Cell, Grid};

/// Parses a MovingAI `.map`. `.`, `G` and `S` are free; `@`, `O`, `T` and `W` are blocked.
///
/// ```
/// let text = "type octile\nheight 2\nwidth 3\nmap\n..@\nT..\n";
/// let g = chs::maps::parse_map(text).unwrap();
/// assert_eq!(g.dims().width, 3);
/// assert_eq!(chs::maps::write_map(&g), "type octile\nheight 2\nwidth 3\nmap\n..@\n@..\n");
/// ```
pub fn parse_map(text: &str) -> Result<Grid, MapError> {
    let mut lines = text
        .lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.trim_end_matches('\r')));
    let (height, width, map_line) = parse_map_header(&mut lines, text.len())?;
    let mut rows = Vec::with_capacity(height as usize);
    let mut row_width = Some(width as usize);
    let mut last_line = map_line;
    for (no, line) in lines {
        last_line = no;
        if line.trim().is_empty() {
            continue;
        }
        if rows.len() == height as usize {
            return Err(MapError::new(
                no,
                format!("more rows than the declared height {height}"),
            ));
        }
        let row = parse_row(line.trim(), no, |ch| match ch {
            '.' | 'G' | 'S' => Some(false),
            '@' | 'O' | 'T' | 'W' => Some(true),
            _ => None,
        })?;
        check_width(&mut row_width, row.len(), no)?;
        rows.push(row);
    }
    if rows.len() != height as usize {
        return Err(MapError::new(
            last_line,
            format!(
                "found {} rows, the header declares height {height}",
                rows.len()
            ),
        ));
    }
    Grid::from_bool_rows(&rows).map_err(|m| MapError::new(0, m.to_string()))
}

/// The height and width a MovingAI `.map` header declares, read without sizing anything
/// by them (the checks of [`parse_map`]'s header; the rows are not read).
pub fn map_header_dims(text: &str) -> Result<(u32, u32), MapError> {
    let mut lines = text
        .lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.trim_end_matches('\r')));
    parse_map_header(&mut lines, text.len()).map(|(h, w, _)| (h, w))
}

/// The `.map` header up to its `map` line: height, width and the `map` line's number,
/// checked against the text's size before anything is sized by them.
fn parse_map_header<'a>(
    lines: &mut impl Iterator<Item = (usize, &'a str)>,
    text_len: usize,
) -> Result<(u32, u32, usize), MapError> {
    let mut height = None;
    let mut width = None;
    let mut saw_type = false;
    let mut map_line = 0;
    for (no, line) in lines.by_ref() {
        let line = line.trim();
        if line.is_empty() {
            continue;
        }
        let mut parts = line.split_whitespace();
        let key = parts.next().unwrap_or_default();
        let value = parts.next();
        match key {
            "type" => saw_type = true,
            "height" | "width" => {
                let v: u32 = value
                    .and_then(|v| v.parse().ok())
                    .filter(|v| *v > 0)
                    .ok_or_else(|| {
                        MapError::new(no, format!("{key} must be a positive integer"))
                    })?;
                if key == "height" {
                    height = Some(v);
                } else {
                    width = Some(v);
                }
            }
            "map" => {
                map_line = no;
                break;
            }
            other => {
                return Err(MapError::new(
                    no,
                    format!("unexpected header line starting with {other:?} (expected type, height, width or map)"),
                ))
            }
        }
    }
    if !saw_type {
        return Err(MapError::new(1, "missing 'type octile' header"));
    }
    if map_line == 0 {
        return Err(MapError::new(0, "missing 'map' line before the rows"));
    }
    let height = height.ok_or_else(|| MapError::new(map_line, "missing 'height' header"))?;
    let width = width.ok_or_else(|| MapError::new(map_line, "missing 'width' header"))?;
    // The header is only a claim: every declared cell must be in the text before anything
    // is sized by it (a 150-byte text may declare 4 billion rows).
    let declared = height as u64 * width as u64;
    if declared > text_len as u64 {
        return Err(MapError::new(
            map_line,
            format!(
                "the header declares {height} x {width} = {declared} cells, but the text has only {} bytes",
                text_len
            ),
        ));
    }
    Ok((height, width, map_line))
}

/// Writes a grid as a MovingAI `.map` (`.` free, `@` blocked).
pub fn write_map(grid: &Grid) -> String {
    let d = grid.dims();
    let mut s = format!("type octile\nheight {}\nwidth {}\nmap\n", d.height, d.width);
    for row in grid.to_ascii_rows() {
        s.push_str(&row);
        s.push('\n');
    }
    s
}

/// One agent of a MovingAI scenario.
#[derive(Clone, Debug, PartialEq)]
pub struct ScenEntry {
    pub bucket: u32,
    pub map: String,
    pub width: u32,
    pub height: u32,
    pub start: Cell,
    pub goal: Cell,
    /// The optimal length stored in the file (8-connected in the benchmark's own files).
    pub optimal: f64,
}

/// Parses a `.scen`. When `grid` is given, every start and goal must be a free cell of it
/// and the declared width and height must match.
pub fn parse_scen(text: &str, grid: Option<&Grid>) -> Result<Vec<ScenEntry>, MapError> {
    let mut entries = Vec::new();
    let mut saw_version = false;
    for (i, line) in text.lines().enumerate() {
        let no = i + 1;
        let line = line.trim_end_matches('\r');
        if line.trim().is_empty() {
            continue;
        }
        if !saw_version {
            let mut p = line.split_whitespace();
            if p.next() != Some("version") || p.next().is_none() {
                return Err(MapError::new(no, "expected 'version 1' as the first line"));
            }
            saw_version = true;
            continue;
        }
        entries.push(parse_scen_line(line, no, grid)?);
    }
    if !saw_version {
        return Err(MapError::new(0, "empty scenario: expected 'version 1'"));
    }
    Ok(entries)
}

/// One agent's line of a `.scen` (line `no`), checked against `grid` when given.
fn parse_scen_line(line: &str, no: usize, grid: Option<&Grid>) -> Result<ScenEntry, MapError> {
    let fields: Vec<&str> = line.split('\t').collect();
    let fields: Vec<&str> = if fields.len() == 9 {
        fields
    } else {
        line.split_whitespace().collect()
    };
    if fields.len() != 9 {
        return Err(MapError::new(
            no,
            format!("expected 9 tab-separated fields, found {}", fields.len()),
        ));
    }
    let num = |k: usize, name: &str| -> Result<u32, MapError> {
        fields[k].parse::<u32>().map_err(|_| {
            MapError::new(
                no,
                format!(
                    "{name} must be a non-negative integer, found {:?}",
                    fields[k]
                ),
            )
        })
    };
    let e = ScenEntry {
        bucket: num(0, "bucket")?,
        map: fields[1].to_string(),
        width: num(2, "width")?,
        height: num(3, "height")?,
        start: Cell::new(num(5, "start y")?, num(4, "start x")?),
        goal: Cell::new(num(7, "goal y")?, num(6, "goal x")?),
        optimal: fields[8].parse::<f64>().map_err(|_| {
            MapError::new(
                no,
                format!("optimal length must be a number, found {:?}", fields[8]),
            )
        })?,
    };
    for (what, c) in [("start", e.start), ("goal", e.goal)] {
        if c.col >= e.width || c.row >= e.height {
            return Err(MapError::new(
                no,
                format!(
                    "{what} x={} y={} lies outside the declared {}x{} map",
                    c.col, c.row, e.width, e.height
                ),
            ));
        }
    }
    if let Some(g) = grid {
        let d = g.dims();
        if d.width != e.width || d.height != e.height {
            return Err(MapError::new(
                no,
                format!(
                    "declares a {}x{} map but the map is {}x{}",
                    e.width, e.height, d.width, d.height
                ),
            ));
        }
        for (what, c) in [("start", e.start), ("goal", e.goal)] {
            if g.blocked_at(c) {
                return Err(MapError::new(
                    no,
                    format!("{what} x={} y={} is a blocked cell", c.col, c.row),
                ));
            }
        }
    }
    Ok(e)
}

/// Writes entries as a `.scen` (`version 1`, tab-separated, x = column).
pub fn write_scen(entries: &[ScenEntry]) -> String {
    let mut s = String::from("version 1\n");
    for e in entries {
        s.push_str(&format!(
            "{}\t{}\t{}\t{}\t{}\t{}\t{}\t{}\t{:.8}\n",
            e.bucket,
            e.map,
            e.width,
            e.height,
            e.start.col,
            e.start.row,
            e.goal.col,
            e.goal.row,
            e.optimal
        ));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    const MAP: &str = "type octile\nheight 3\nwidth 4\nmap\n..@.\nT...\n.G.O\n";

    #[test]
    fn map_round_trip() {
        let g = parse_map(MAP).unwrap();
        assert!(g.blocked_at(Cell::new(0, 2)));
        assert!(g.blocked_at(Cell::new(1, 0)));
        assert!(!g.blocked_at(Cell::new(2, 1)));
        assert!(g.blocked_at(Cell::new(2, 3)));
        assert_eq!(parse_map(&write_map(&g)).unwrap(), g);
    }

    #[test]
    fn map_errors_name_the_line() {
        let e = parse_map("type octile\nheight 3\nwidth 4\nmap\n..@.\n..\n....\n").unwrap_err();
        assert_eq!(e.line, 6);
        let e = parse_map("type octile\nheight x\nwidth 4\nmap\n").unwrap_err();
        assert_eq!(e.line, 2);
        let e = parse_map("type octile\nheight 3\nwidth 4\nmap\n....\n....\n").unwrap_err();
        assert!(e.message.contains("found 2 rows"), "{e}");
        let e = parse_map("type octile\nheight 1\nwidth 2\nmap\n.?\n").unwrap_err();
        assert_eq!(e.line, 5);
        assert!(e.message.contains("column 2"));
    }

    #[test]
    fn scen_x_is_the_column() {
        let g = parse_map(MAP).unwrap();
        let text = "version 1\n0\tm.map\t4\t3\t3\t0\t1\t2\t3.5\n";
        let s = parse_scen(text, Some(&g)).unwrap();
        assert_eq!(s[0].start, Cell::new(0, 3));
        assert_eq!(s[0].goal, Cell::new(2, 1));
        let back = parse_scen(&write_scen(&s), Some(&g)).unwrap();
        assert_eq!(back, s);
    }

    #[test]
    fn scen_errors() {
        let g = parse_map(MAP).unwrap();
        let blocked = "version 1\n0\tm.map\t4\t3\t2\t0\t1\t2\t3.5\n";
        let e = parse_scen(blocked, Some(&g)).unwrap_err();
        assert_eq!(e.line, 2);
        assert!(e.message.contains("blocked"));
        let short = "version 1\n0\tm.map\t4\t3\t2\n";
        assert!(parse_scen(short, None).unwrap_err().message.contains("9"));
        assert_eq!(parse_scen("0\tm\n", None).unwrap_err().line, 1);
    }

    #[test]
    fn a_header_larger_than_its_text_is_refused_before_anything_is_sized() {
        // About 60 bytes declaring 4 billion rows: refused, not allocated.
        let text = "type octile\nheight 4294967295\nwidth 4294967295\nmap\n..\n";
        let e = parse_map(text).unwrap_err();
        assert!(e.message.contains("declares"), "{e}");
        let e = parse_map("type octile\nheight 4294967295\nwidth 1\nmap\n.\n").unwrap_err();
        assert!(e.message.contains("only"), "{e}");
    }
}
