//! The plain ASCII map format: one line per row, `.` free, `@` or `#` blocked.

use super::error::MapError;
use crate::grid::Grid;

/// Parses rows of `.` (free) and `@` / `#` (blocked). Blank lines at the start and end
/// are ignored; every row must have the same length.
///
/// ```
/// let g = chs::maps::parse_ascii("..@\n#..\n").unwrap();
/// assert_eq!((g.dims().height, g.dims().width), (2, 3));
/// assert!(g.blocked_at(chs::grid::Cell::new(1, 0)));
/// ```
pub fn parse_ascii(text: &str) -> Result<Grid, MapError> {
    let lines: Vec<(usize, &str)> = text
        .lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.trim_end_matches('\r')))
        .collect();
    let first = lines.iter().position(|(_, l)| !l.trim().is_empty());
    let last = lines.iter().rposition(|(_, l)| !l.trim().is_empty());
    let (Some(first), Some(last)) = (first, last) else {
        return Err(MapError::new(0, "the map has no rows"));
    };
    let mut rows = Vec::with_capacity(last - first + 1);
    let mut width = None;
    for &(line_no, line) in &lines[first..=last] {
        let line = line.trim();
        let row = parse_row(line, line_no, |ch| match ch {
            '.' => Some(false),
            '@' | '#' => Some(true),
            _ => None,
        })?;
        check_width(&mut width, row.len(), line_no)?;
        rows.push(row);
    }
    Grid::from_bool_rows(&rows).map_err(|m| MapError::new(0, m.to_string()))
}

/// Renders a grid in the ASCII format (`.` and `@`), one row per line.
pub fn to_ascii(grid: &Grid) -> String {
    let mut s = grid.to_ascii_rows().join("\n");
    s.push('\n');
    s
}

pub(super) fn parse_row(
    line: &str,
    line_no: usize,
    classify: impl Fn(char) -> Option<bool>,
) -> Result<Vec<bool>, MapError> {
    line.chars()
        .enumerate()
        .map(|(col, ch)| {
            classify(ch).ok_or_else(|| {
                MapError::new(
                    line_no,
                    format!("unexpected character {ch:?} in column {}", col + 1),
                )
            })
        })
        .collect()
}

pub(super) fn check_width(
    width: &mut Option<usize>,
    len: usize,
    line_no: usize,
) -> Result<(), MapError> {
    match *width {
        None if len == 0 => Err(MapError::new(line_no, "empty row")),
        None => {
            *width = Some(len);
            Ok(())
        }
        Some(w) if w != len => Err(MapError::new(
            line_no,
            format!("row has {len} cells, expected {w} like the first row"),
        )),
        Some(_) => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip() {
        let text = "..@\n#..\n...\n";
        let g = parse_ascii(text).unwrap();
        assert_eq!(to_ascii(&g), "..@\n@..\n...\n");
        assert_eq!(parse_ascii(&to_ascii(&g)).unwrap(), g);
    }

    #[test]
    fn errors_name_the_line() {
        let e = parse_ascii("...\n.x.\n").unwrap_err();
        assert_eq!(e.line, 2);
        assert!(e.to_string().contains("'x'"), "{e}");
        let e = parse_ascii("...\n..\n").unwrap_err();
        assert_eq!(e.line, 2);
        assert!(e.message.contains("expected 3"));
        assert!(parse_ascii("\n\n").is_err());
    }
}
