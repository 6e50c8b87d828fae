//! POGEMA's own map strings, with their start and target pools.
//!
//! pogema-benchmark's `wfi_warehouse` (the map of its published lifelong numbers) is a
//! POGEMA grid string: `#` obstacle, `.` and `!` free, `@` a free cell where a robot may
//! start, `$` a free cell that may be a goal. POGEMA then draws starts from the `@` pool
//! and every goal, the lifelong ones included, from the `$` pool (`GridConfig`'s
//! `possible_agents_xy` / `possible_targets_xy`, `generate_from_possible_positions` and
//! `generate_from_possible_targets` in CognitiveAISystems/pogema). The MovingAI copy of the
//! map drops the pools, and with them the benchmark's protocol; this parser keeps them, so
//! `chs bench --map wfi_warehouse.pogema.txt` runs the published setting.

use super::error::MapError;
use crate::grid::{Cell, Grid};
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// A POGEMA map: the grid and its pools (row-major; empty when the map has none).
#[derive(Clone, Debug, PartialEq)]
pub struct PogemaMap {
    pub grid: Grid,
    /// `@` cells: where robots may start.
    pub starts: Vec<Cell>,
    /// `$` cells: where goals are drawn.
    pub targets: Vec<Cell>,
}

/// True when `text` reads as a POGEMA grid string rather than the plain ASCII format: it
/// uses `!` or `$`, which only POGEMA's symbols have.
pub fn looks_like_pogema(text: &str) -> bool {
    !text.trim_start().starts_with("type") && text.contains(['!', '$'])
}

/// Parses a POGEMA grid string (one row per line; blank lines around it are ignored).
///
/// ```
/// let m = chs::maps::parse_pogema("@!$\n#.$\n").unwrap();
/// assert_eq!(m.starts, vec![chs::grid::Cell::new(0, 0)]);
/// assert_eq!(m.targets.len(), 2);
/// assert!(m.grid.blocked_at(chs::grid::Cell::new(1, 0)));
/// ```
pub fn parse_pogema(text: &str) -> Result<PogemaMap, MapError> {
    let lines: Vec<(usize, &str)> = text
        .lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.trim()))
        .filter(|(_, l)| !l.is_empty())
        .collect();
    if lines.is_empty() {
        return Err(MapError::whole("the map has no rows"));
    }
    let width = lines[0].1.chars().count();
    let mut rows = Vec::with_capacity(lines.len());
    let (mut starts, mut targets) = (Vec::new(), Vec::new());
    for (r, &(line_no, line)) in lines.iter().enumerate() {
        if line.chars().count() != width {
            return Err(MapError::new(
                line_no,
                format!(
                    "row has {} cells, the first row {width}",
                    line.chars().count()
                ),
            ));
        }
        let mut row = Vec::with_capacity(width);
        for (c, ch) in line.chars().enumerate() {
            let cell = Cell::new(r as u32, c as u32);
            row.push(match ch {
                '#' => true,
                '.' | '!' => false,
                '@' => {
                    starts.push(cell);
                    false
                }
                '$' => {
                    targets.push(cell);
                    false
                }
                other => {
                    return Err(MapError::new(
                        line_no,
                        format!(
                            "unknown symbol {other:?} in column {} (POGEMA uses # . ! @ $)",
                            c + 1
                        ),
                    ))
                }
            });
        }
        rows.push(row);
    }
    let grid = Grid::from_bool_rows(&rows).map_err(|m| MapError::whole(m.to_string()))?;
    Ok(PogemaMap {
        grid,
        starts,
        targets,
    })
}

impl PogemaMap {
    /// Starts and goals for `n` robots as POGEMA draws them from the pools: each pool
    /// shuffled by the seed, the first `n` of each (numpy's generator is not ChaCha8, so
    /// the draws differ from POGEMA's own, the rule does not).
    pub fn place(&self, n: usize, seed: u64) -> Result<(Vec<Cell>, Vec<Cell>), MapError> {
        if n > self.starts.len() || n > self.targets.len() {
            return Err(MapError::whole(format!(
                "cannot place {n} robots: the map has {} start cells (@) and {} target cells ($)",
                self.starts.len(),
                self.targets.len()
            )));
        }
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x9063_3a00);
        let (mut s, mut g) = (self.starts.clone(), self.targets.clone());
        s.shuffle(&mut rng);
        g.shuffle(&mut rng);
        s.truncate(n);
        g.truncate(n);
        Ok((s, g))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn symbols_and_pools() {
        let m = parse_pogema("\n!@@!\n#$$#\n").unwrap();
        assert_eq!((m.grid.dims().height, m.grid.dims().width), (2, 4));
        assert_eq!(m.grid.free_count(), 6);
        assert_eq!(m.starts, vec![Cell::new(0, 1), Cell::new(0, 2)]);
        assert_eq!(m.targets, vec![Cell::new(1, 1), Cell::new(1, 2)]);
        let (s, g) = m.place(2, 3).unwrap();
        assert_eq!(s.len(), 2);
        assert!(g.iter().all(|c| m.targets.contains(c)));
        assert_eq!((s.clone(), g.clone()), m.place(2, 3).unwrap());
        assert!(m
            .place(3, 0)
            .unwrap_err()
            .to_string()
            .contains("start cells"));
        assert!(looks_like_pogema("!@\n") && !looks_like_pogema("..@\n"));
    }

    #[test]
    fn bad_maps_are_refused_with_their_line() {
        let e = parse_pogema("!!\n!x\n").unwrap_err();
        assert_eq!(e.line, 2);
        assert!(e.to_string().contains("'x'"), "{e}");
        assert!(parse_pogema("!!\n!\n")
            .unwrap_err()
            .to_string()
            .contains("row has 1"));
        assert!(parse_pogema("\n\n").is_err());
    }

    #[test]
    fn the_shared_wfi_warehouse_has_its_pools() {
        let path = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../shared/maps/wfi_warehouse.pogema.txt"
        );
        let Ok(text) = std::fs::read_to_string(path) else {
            return; // the shared maps are not part of every checkout
        };
        let m = parse_pogema(&text).unwrap();
        assert_eq!((m.grid.dims().height, m.grid.dims().width), (33, 46));
        assert_eq!((m.starts.len(), m.targets.len()), (192, 480));
        assert_eq!(m.grid.len() - m.grid.free_count(), 240);
    }
}
