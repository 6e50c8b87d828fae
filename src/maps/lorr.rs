//! LoRR-style warehouse floors for lifelong benchmarks at warehouse scale.
//!
//! The League of Robot Runners runs up to 10,000 robots on 500 x 140 warehouses
//! (`warehouse_large`, `sortation_large`): long rows of racks separated by aisles, open
//! floor along the two short edges where the work stations are. The MovingAI warehouse maps
//! have the racks but no stations, and a lifelong task stream needs both kinds of place (a
//! robot fetches at a rack, delivers at a station: the simulator's `TaskStream`). This
//! generator builds such a floor and says which cells are stations and which are pick
//! cells beside racks, so that `chs bench --lorr` can run the competition's kind of
//! instance without shipping its map files.
//!
//! Deterministic in the spec: the seed chooses the station rows and which racks are left
//! out ([`LorrSpec::missing`]); everything else follows the parameters.

use super::error::MapError;
use crate::grid::{Cell, Grid};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// The layout of a generated warehouse. Racks are `rack_depth` x `rack_length` blocks laid
/// out in rows; between two rows runs an aisle `aisle` rows high, between two racks of a
/// row a cross aisle `cross_aisle` columns wide; a free border `aisle` rows high runs along
/// the top and the bottom, and `margin` free columns on the left and on the right hold the
/// stations. The racks fill the interior as far as whole racks fit, centred.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LorrSpec {
    /// Rows of the floor (LoRR: 140).
    pub height: u32,
    /// Columns of the floor (LoRR: 500).
    pub width: u32,
    /// Cells of one rack along its row.
    pub rack_length: u32,
    /// Rows of one rack (2: a back-to-back rack, each row picked from its own aisle).
    pub rack_depth: u32,
    /// Height of the aisles between rack rows (and of the top and bottom border).
    pub aisle: u32,
    /// Width of the cross aisles between the racks of a row.
    pub cross_aisle: u32,
    /// Free columns on each short side (the station area).
    pub margin: u32,
    /// Stations on each short side: cells of the outermost column, rows drawn by the seed.
    pub stations: u32,
    /// Fraction of racks left out at random, in `[0, 1)` (0: every rack stands).
    pub missing: f64,
    pub seed: u64,
}

impl LorrSpec {
    /// The LoRR-sized floor: 140 x 500, racks 2 x 10, 2-row aisles, 2-column cross aisles,
    /// 8 free columns and 24 stations on each short side, every rack standing.
    pub fn large(seed: u64) -> Self {
        LorrSpec {
            height: 140,
            width: 500,
            rack_length: 10,
            rack_depth: 2,
            aisle: 2,
            cross_aisle: 2,
            margin: 8,
            stations: 24,
            missing: 0.0,
            seed,
        }
    }

    /// The same layout on a floor of `height` x `width`.
    pub fn sized(height: u32, width: u32, seed: u64) -> Self {
        LorrSpec {
            height,
            width,
            stations: (height / 6).max(1),
            ..LorrSpec::large(seed)
        }
    }
}

/// A generated warehouse: the map, its stations and its pick cells (the free cells beside a
/// rack, where a robot fetches), each list in row-major order.
#[derive(Clone, Debug, PartialEq)]
pub struct Floor {
    pub grid: Grid,
    pub stations: Vec<Cell>,
    pub shelves: Vec<Cell>,
}

/// Builds the floor of `spec`.
///
/// ```
/// let f = chs::maps::lorr_warehouse(&chs::maps::LorrSpec::large(1)).unwrap();
/// assert_eq!((f.grid.dims().height, f.grid.dims().width), (140, 500));
/// assert_eq!(f.stations.len(), 48);
/// assert!(f.shelves.len() > 10_000);
/// ```
pub fn lorr_warehouse(spec: &LorrSpec) -> Result<Floor, MapError> {
    check(spec)?;
    let (h, w) = (spec.height, spec.width);
    let fit = |side: u32, block: u32, gap: u32| (side + gap) / (block + gap);
    let inner_w = w - 2 * spec.margin;
    let inner_h = h - 2 * spec.aisle;
    let cols = fit(inner_w, spec.rack_length, spec.cross_aisle);
    let rows = fit(inner_h, spec.rack_depth, spec.aisle);
    if cols == 0 || rows == 0 {
        return Err(MapError::whole(format!(
            "a {h}x{w} warehouse with margin {} and aisle {} has no room for one {}x{} rack",
            spec.margin, spec.aisle, spec.rack_depth, spec.rack_length
        )));
    }
    let used_w = cols * spec.rack_length + (cols - 1) * spec.cross_aisle;
    let used_h = rows * spec.rack_depth + (rows - 1) * spec.aisle;
    let c0 = spec.margin + (inner_w - used_w) / 2;
    let r0 = spec.aisle + (inner_h - used_h) / 2;
    let mut rng = ChaCha8Rng::seed_from_u64(spec.seed ^ 0x10ff_a11e);
    let mut g = Grid::new(h, w);
    for br in 0..rows {
        for bc in 0..cols {
            if spec.missing > 0.0 && rng.random::<f64>() < spec.missing {
                continue;
            }
            let top = r0 + br * (spec.rack_depth + spec.aisle);
            let left = c0 + bc * (spec.rack_length + spec.cross_aisle);
            for r in top..top + spec.rack_depth {
                for c in left..left + spec.rack_length {
                    let i = g.idx(Cell::new(r, c));
                    g.set_blocked(i, true);
                }
            }
        }
    }
    let mut station_rows: Vec<u32> = (spec.aisle..h - spec.aisle).collect();
    station_rows.shuffle(&mut rng);
    let mut picked: Vec<u32> = station_rows[..spec.stations as usize].to_vec();
    picked.sort_unstable();
    let mut stations = Vec::with_capacity(2 * picked.len());
    for &r in &picked {
        stations.push(Cell::new(r, 0));
        stations.push(Cell::new(r, w - 1));
    }
    let d = g.dims();
    let shelves: Vec<Cell> = (0..g.len() as u32)
        .filter(|&i| {
            !g.blocked_at(d.cell(i)) && d.neighbors(i).into_iter().any(|n| g.blocked_at(d.cell(n)))
        })
        .map(|i| d.cell(i))
        .collect();
    if shelves.is_empty() {
        return Err(MapError::whole(
            "the warehouse has no rack left (missing is too high for this floor)",
        ));
    }
    Ok(Floor {
        grid: g,
        stations,
        shelves,
    })
}

fn check(spec: &LorrSpec) -> Result<(), MapError> {
    let max = super::generate::MAX_SIDE;
    for (name, v) in [("height", spec.height), ("width", spec.width)] {
        if v == 0 || v > max {
            return Err(MapError::whole(format!(
                "warehouse {name} must be in 1..={max}, got {v}"
            )));
        }
    }
    for (name, v) in [
        ("rack_length", spec.rack_length),
        ("rack_depth", spec.rack_depth),
        ("aisle", spec.aisle),
        ("cross_aisle", spec.cross_aisle),
        ("margin", spec.margin),
        ("stations", spec.stations),
    ] {
        if v == 0 {
            return Err(MapError::whole(format!(
                "warehouse {name} must be at least 1"
            )));
        }
    }
    if !(0.0..1.0).contains(&spec.missing) {
        return Err(MapError::whole(format!(
            "warehouse missing must be in [0, 1), got {}",
            spec.missing
        )));
    }
    if 2 * spec.margin >= spec.width || 2 * spec.aisle >= spec.height {
        return Err(MapError::whole(format!(
            "a {}x{} warehouse is too small for margin {} and aisle {}",
            spec.height, spec.width, spec.margin, spec.aisle
        )));
    }
    let rows = spec.height - 2 * spec.aisle;
    if spec.stations > rows {
        return Err(MapError::whole(format!(
            "{} stations per side do not fit in the {rows} rows between the borders",
            spec.stations
        )));
    }
    Ok(())
}

impl Floor {
    /// Starts and first goals for `n` robots, POGEMA-style nested (the first `k` of an
    /// `n`-robot placement are the `k`-robot placement): starts distinct free cells, first
    /// goals distinct pick cells (a robot's first errand is a fetch), never its own start.
    pub fn place(&self, n: usize, seed: u64) -> Result<(Vec<Cell>, Vec<Cell>), MapError> {
        let free: Vec<u32> = (0..self.grid.len() as u32)
            .filter(|&i| !self.grid.blocked_at(self.grid.cell(i)))
            .collect();
        if n > free.len() || n > self.shelves.len() {
            return Err(MapError::whole(format!(
                "cannot place {n} robots: the warehouse has {} free cells and {} pick cells",
                free.len(),
                self.shelves.len()
            )));
        }
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5eed_f100);
        let mut used_start = vec![false; self.grid.len()];
        let mut used_goal = vec![false; self.shelves.len()];
        let (mut starts, mut goals) = (Vec::with_capacity(n), Vec::with_capacity(n));
        for agent in 0..n {
            let s = loop {
                let s = free[rng.random_range(0..free.len())];
                if !used_start[s as usize] {
                    break s;
                }
            };
            used_start[s as usize] = true;
            let start = self.grid.cell(s);
            // n <= |shelves| leaves an untaken pick cell; it must not be the start itself.
            let start_free_shelf = self
                .shelves
                .binary_search_by_key(&(start.row, start.col), |c| (c.row, c.col))
                .is_ok_and(|k| !used_goal[k]);
            if self.shelves.len() - agent == 1 && start_free_shelf {
                return Err(MapError::whole(format!(
                    "cannot place {n} robots: no pick cell left that is not a start"
                )));
            }
            let g = loop {
                let k = rng.random_range(0..self.shelves.len());
                if !used_goal[k] && self.shelves[k] != start {
                    break k;
                }
            };
            used_goal[g] = true;
            starts.push(start);
            goals.push(self.shelves[g]);
        }
        Ok((starts, goals))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grid::UNREACHABLE;

    fn small(seed: u64) -> LorrSpec {
        LorrSpec {
            missing: 0.2,
            ..LorrSpec::sized(40, 90, seed)
        }
    }

    #[test]
    fn every_free_cell_is_connected() {
        for spec in [LorrSpec::large(3), small(1), small(2)] {
            let f = lorr_warehouse(&spec).unwrap();
            let labels = f.grid.components();
            let first = labels.iter().find(|l| **l != UNREACHABLE).unwrap();
            assert!(labels.iter().all(|l| *l == UNREACHABLE || l == first));
            assert!(f.grid.free_count() < f.grid.len());
        }
    }

    #[test]
    fn shelves_touch_racks_and_are_reached_from_the_aisles() {
        let f = lorr_warehouse(&small(4)).unwrap();
        let d = f.grid.dims();
        let dist = crate::distance::bfs(&f.grid, f.grid.idx(f.stations[0]));
        for &s in &f.shelves {
            let i = f.grid.idx(s);
            assert!(!f.grid.blocked_at(s));
            assert!(
                d.neighbors(i)
                    .into_iter()
                    .any(|n| f.grid.blocked_at(d.cell(n))),
                "{s}"
            );
            assert_ne!(dist[i as usize], UNREACHABLE, "{s}");
        }
        // Every rack cell has a pick cell beside it (no rack is walled in).
        for i in 0..f.grid.len() as u32 {
            if f.grid.blocked_at(d.cell(i)) {
                let rack_or_pick =
                    |n: u32| f.grid.blocked_at(d.cell(n)) || f.shelves.contains(&d.cell(n));
                assert!(d.neighbors(i).into_iter().all(rack_or_pick));
                assert!(d
                    .neighbors(i)
                    .into_iter()
                    .any(|n| !f.grid.blocked_at(d.cell(n))));
            }
        }
        for s in &f.stations {
            assert!(s.col == 0 || s.col == d.width - 1);
            assert!(!f.grid.blocked_at(*s));
        }
    }

    #[test]
    fn the_seed_decides_everything() {
        assert_eq!(lorr_warehouse(&small(7)), lorr_warehouse(&small(7)));
        assert_ne!(
            lorr_warehouse(&small(7)).unwrap(),
            lorr_warehouse(&small(8)).unwrap()
        );
        let f = lorr_warehouse(&small(7)).unwrap();
        assert_eq!(f.place(30, 5).unwrap(), f.place(30, 5).unwrap());
        let (s30, g30) = f.place(30, 5).unwrap();
        let (s10, g10) = f.place(10, 5).unwrap();
        assert_eq!((&s30[..10], &g30[..10]), (&s10[..], &g10[..]));
        let inst = crate::maps::instance::Instance {
            grid: f.grid.clone(),
            starts: s30,
            goals: g30,
        };
        inst.validate().unwrap();
    }

    #[test]
    fn bad_specs_are_refused() {
        let bad = |f: &dyn Fn(&mut LorrSpec)| {
            let mut s = small(0);
            f(&mut s);
            lorr_warehouse(&s).unwrap_err().to_string()
        };
        assert!(bad(&|s| s.width = 0).contains("width"));
        assert!(bad(&|s| s.aisle = 0).contains("aisle"));
        assert!(bad(&|s| s.missing = 1.0).contains("missing"));
        assert!(bad(&|s| s.stations = 1000).contains("stations"));
        assert!(bad(&|s| s.margin = 45).contains("too small"));
        assert!(bad(&|s| s.rack_length = 200).contains("no room"));
        let f = lorr_warehouse(&small(0)).unwrap();
        assert!(f.place(1_000_000, 0).is_err());
    }
}
