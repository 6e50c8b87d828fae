//! Map generators: POGEMA-style random maps, mazes and warehouse layouts.
//!
//! All generators are deterministic in their seed (ChaCha8), so an instance is named by
//! its parameters alone.

use super::error::MapError;
use crate::grid::{Cell, Grid};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// The largest side a generator accepts, so that a typo cannot allocate gigabytes.
pub const MAX_SIDE: u32 = 4096;

/// A random map as POGEMA makes it: every cell an independent Bernoulli(`density`) draw.
///
/// ```
/// let g = chs::maps::random_grid(40, 40, 0.3, 7).unwrap();
/// assert!((g.density() - 0.3).abs() < 0.05);
/// ```
pub fn random_grid(height: u32, width: u32, density: f64, seed: u64) -> Result<Grid, MapError> {
    check_side("height", height)?;
    check_side("width", width)?;
    if !(0.0..1.0).contains(&density) || density.is_nan() {
        return Err(MapError::whole(format!(
            "density must be in [0, 1), got {density}"
        )));
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut g = Grid::new(height, width);
    for i in 0..g.len() as u32 {
        let b = rng.random::<f64>() < density;
        g.set_blocked(i, b);
    }
    Ok(g)
}

/// A perfect maze (one path between any two corridor cells) carved by a randomized
/// depth-first search on a lattice of `corridor`-wide cells separated by `wall`-wide walls.
pub fn maze(
    height: u32,
    width: u32,
    corridor: u32,
    wall: u32,
    seed: u64,
) -> Result<Grid, MapError> {
    check_side("height", height)?;
    check_side("width", width)?;
    if corridor == 0 || wall == 0 {
        return Err(MapError::whole(
            "maze corridor and wall widths must be at least 1",
        ));
    }
    let unit = corridor + wall;
    let nr = (height + wall) / unit;
    let nc = (width + wall) / unit;
    if nr == 0 || nc == 0 {
        return Err(MapError::whole(format!(
            "a {height}x{width} map cannot hold one maze cell of corridor {corridor}"
        )));
    }
    let mut g = Grid::new(height, width);
    for i in 0..g.len() as u32 {
        g.set_blocked(i, true);
    }
    let carve = |g: &mut Grid, r0: u32, c0: u32, h: u32, w: u32| {
        for r in r0..(r0 + h).min(height) {
            for c in c0..(c0 + w).min(width) {
                let i = g.idx(Cell::new(r, c));
                g.set_blocked(i, false);
            }
        }
    };
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut visited = vec![false; (nr * nc) as usize];
    let mut stack = vec![(0u32, 0u32)];
    visited[0] = true;
    carve(&mut g, 0, 0, corridor, corridor);
    while let Some(&(r, c)) = stack.last() {
        let mut options = Vec::with_capacity(4);
        if r > 0 && !visited[((r - 1) * nc + c) as usize] {
            options.push((r - 1, c));
        }
        if r + 1 < nr && !visited[((r + 1) * nc + c) as usize] {
            options.push((r + 1, c));
        }
        if c > 0 && !visited[(r * nc + c - 1) as usize] {
            options.push((r, c - 1));
        }
        if c + 1 < nc && !visited[(r * nc + c + 1) as usize] {
            options.push((r, c + 1));
        }
        if options.is_empty() {
            stack.pop();
            continue;
        }
        let (nr2, nc2) = options[rng.random_range(0..options.len())];
        visited[(nr2 * nc + nc2) as usize] = true;
        let (top, left) = (r.min(nr2) * unit, c.min(nc2) * unit);
        // Carve both cells and the wall between them as one rectangle.
        if nr2 != r {
            carve(&mut g, top, c * unit, corridor * 2 + wall, corridor);
        } else {
            carve(&mut g, r * unit, left, corridor, corridor * 2 + wall);
        }
        stack.push((nr2, nc2));
    }
    Ok(g)
}

/// A warehouse floor: a margin of free cells around rows of shelf blocks separated by aisles.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WarehouseSpec {
    /// Shelf blocks per column of blocks (vertical count).
    pub block_rows: u32,
    /// Shelf blocks per row of blocks (horizontal count).
    pub block_cols: u32,
    /// Width of one shelf block in cells.
    pub shelf_width: u32,
    /// Height of one shelf block in cells.
    pub shelf_height: u32,
    /// Width of the aisles between blocks.
    pub aisle: u32,
    /// Free border around the shelves (where docks and stations are).
    pub margin: u32,
}

impl Default for WarehouseSpec {
    /// Roughly the MovingAI `warehouse-10-20-10-2-1` pattern, scaled down.
    fn default() -> Self {
        WarehouseSpec {
            block_rows: 6,
            block_cols: 3,
            shelf_width: 10,
            shelf_height: 2,
            aisle: 1,
            margin: 3,
        }
    }
}

impl WarehouseSpec {
    /// `(height, width)` of the floor this spec produces.
    pub fn dims(&self) -> (u32, u32) {
        let h = 2 * self.margin
            + self.block_rows * self.shelf_height
            + self.block_rows.saturating_sub(1) * self.aisle;
        let w = 2 * self.margin
            + self.block_cols * self.shelf_width
            + self.block_cols.saturating_sub(1) * self.aisle;
        (h, w)
    }
}

/// A warehouse floor of exactly `height` x `width`: 2-cell shelf rows, 2-cell aisles and a
/// 2-cell margin, as many shelf blocks as fit (the rest of the floor is free).
///
/// ```
/// let g = chs::maps::warehouse_fitting(40, 60).unwrap();
/// assert_eq!((g.dims().height, g.dims().width), (40, 60));
/// assert!(g.density() > 0.2);
/// ```
pub fn warehouse_fitting(height: u32, width: u32) -> Result<Grid, MapError> {
    check_side("height", height)?;
    check_side("width", width)?;
    let (margin, aisle, shelf_height) = (2, 2, 2);
    let shelf_width = if width >= 30 { 8 } else { 3 };
    let fit = |side: u32, block: u32| (side.saturating_sub(2 * margin) + aisle) / (block + aisle);
    let spec = WarehouseSpec {
        block_rows: fit(height, shelf_height),
        block_cols: fit(width, shelf_width),
        shelf_width,
        shelf_height,
        aisle,
        margin,
    };
    let mut g = Grid::new(height, width);
    if spec.block_rows == 0 || spec.block_cols == 0 {
        return Ok(g);
    }
    let shelves = warehouse(&spec)?;
    let (h, w) = spec.dims();
    for r in 0..h.min(height) {
        for c in 0..w.min(width) {
            if shelves.blocked_at(Cell::new(r, c)) {
                let i = g.idx(Cell::new(r, c));
                g.set_blocked(i, true);
            }
        }
    }
    Ok(g)
}

/// Builds the warehouse floor described by `spec`.
pub fn warehouse(spec: &WarehouseSpec) -> Result<Grid, MapError> {
    if spec.block_rows == 0
        || spec.block_cols == 0
        || spec.shelf_width == 0
        || spec.shelf_height == 0
    {
        return Err(MapError::whole(
            "warehouse needs at least one shelf block of at least one cell",
        ));
    }
    if spec.aisle == 0 {
        return Err(MapError::whole(
            "warehouse aisles must be at least 1 cell wide",
        ));
    }
    let (h, w) = spec.dims();
    check_side("height", h)?;
    check_side("width", w)?;
    let mut g = Grid::new(h, w);
    for br in 0..spec.block_rows {
        for bc in 0..spec.block_cols {
            let r0 = spec.margin + br * (spec.shelf_height + spec.aisle);
            let c0 = spec.margin + bc * (spec.shelf_width + spec.aisle);
            for r in r0..r0 + spec.shelf_height {
                for c in c0..c0 + spec.shelf_width {
                    let i = g.idx(Cell::new(r, c));
                    g.set_blocked(i, true);
                }
            }
        }
    }
    Ok(g)
}

/// A generated map, as the CLI and the service name it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase", deny_unknown_fields)]
pub enum MapSpec {
    Random {
        height: u32,
        width: u32,
        density: f64,
        seed: u64,
    },
    Maze {
        height: u32,
        width: u32,
        #[serde(default = "default_corridor")]
        corridor: u32,
        #[serde(default = "default_wall")]
        wall: u32,
        seed: u64,
    },
    Warehouse(WarehouseSpec),
}

fn default_corridor() -> u32 {
    2
}
fn default_wall() -> u32 {
    1
}

impl MapSpec {
    pub fn build(&self) -> Result<Grid, MapError> {
        match *self {
            MapSpec::Random {
                height,
                width,
                density,
                seed,
            } => random_grid(height, width, density, seed),
            MapSpec::Maze {
                height,
                width,
                corridor,
                wall,
                seed,
            } => maze(height, width, corridor, wall, seed),
            MapSpec::Warehouse(ref s) => warehouse(s),
        }
    }
}

fn check_side(name: &str, v: u32) -> Result<(), MapError> {
    if v == 0 || v > MAX_SIDE {
        Err(MapError::whole(format!(
            "map {name} must be in 1..={MAX_SIDE}, got {v}"
        )))
    } else {
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grid::UNREACHABLE;

    #[test]
    fn random_is_deterministic_and_near_density() {
        let a = random_grid(64, 64, 0.3, 11).unwrap();
        let b = random_grid(64, 64, 0.3, 11).unwrap();
        let c = random_grid(64, 64, 0.3, 12).unwrap();
        assert_eq!(a, b);
        assert_ne!(a, c);
        assert!((a.density() - 0.3).abs() < 0.03, "{}", a.density());
        assert_eq!(random_grid(8, 8, 0.0, 1).unwrap().free_count(), 64);
        assert!(random_grid(8, 8, 1.0, 1).is_err());
        assert!(random_grid(0, 8, 0.1, 1).is_err());
    }

    #[test]
    fn maze_is_connected() {
        let g = maze(32, 32, 2, 1, 5).unwrap();
        let labels = g.components();
        let first = labels.iter().find(|l| **l != UNREACHABLE).unwrap();
        assert!(labels.iter().all(|l| *l == UNREACHABLE || l == first));
        assert!(g.density() > 0.2 && g.density() < 0.7, "{}", g.density());
    }

    #[test]
    fn warehouse_has_aisles_between_shelves() {
        let s = WarehouseSpec::default();
        let g = warehouse(&s).unwrap();
        assert_eq!((g.dims().height, g.dims().width), s.dims());
        assert!(g.blocked_at(Cell::new(s.margin, s.margin)));
        assert!(!g.blocked_at(Cell::new(s.margin + s.shelf_height, s.margin)));
        let labels = g.components();
        let free: Vec<_> = labels.iter().filter(|l| **l != UNREACHABLE).collect();
        assert!(free.iter().all(|l| **l == *free[0]));
    }
}
