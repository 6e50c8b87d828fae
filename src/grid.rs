//! The 4-connected grid every other module works on.
//!
//! Coordinates are `(row, col)` as in POGEMA; a cell is also addressed by its flat
//! index `row * width + col`, which is what the planners store. Actions use POGEMA's
//! indices: `0 wait, 1 up, 2 down, 3 left, 4 right`.

use serde::{Deserialize, Serialize};
use std::collections::VecDeque;
use std::fmt;

/// A cell of the grid as `(row, col)`.
///
/// Rows grow downwards, columns to the right (MovingAI's `y` is the row, `x` the column).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct Cell {
    pub row: u32,
    pub col: u32,
}

impl Cell {
    pub const fn new(row: u32, col: u32) -> Self {
        Cell { row, col }
    }

    /// Manhattan distance, the admissible heuristic on a 4-connected grid.
    pub fn manhattan(self, other: Cell) -> u32 {
        self.row.abs_diff(other.row) + self.col.abs_diff(other.col)
    }

    /// Chebyshev distance, which decides whether a cell is inside an observation window.
    pub fn chebyshev(self, other: Cell) -> u32 {
        self.row
            .abs_diff(other.row)
            .max(self.col.abs_diff(other.col))
    }
}

impl fmt::Display for Cell {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "({}, {})", self.row, self.col)
    }
}

/// One move of one agent, with POGEMA's indices.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Action {
    #[default]
    Wait = 0,
    Up = 1,
    Down = 2,
    Left = 3,
    Right = 4,
}

impl Action {
    /// All actions in index order.
    pub const ALL: [Action; 5] = [
        Action::Wait,
        Action::Up,
        Action::Down,
        Action::Left,
        Action::Right,
    ];
    /// The four moves (every action but `Wait`).
    pub const MOVES: [Action; 4] = [Action::Up, Action::Down, Action::Left, Action::Right];

    /// POGEMA's action index.
    pub fn index(self) -> u8 {
        self as u8
    }

    /// The action with POGEMA's index `i`, or `None` when `i > 4`.
    pub fn from_index(i: u8) -> Option<Action> {
        Action::ALL.get(i as usize).copied()
    }

    /// The lower-case name used on the wire (`wait`, `up`, ...).
    pub fn name(self) -> &'static str {
        match self {
            Action::Wait => "wait",
            Action::Up => "up",
            Action::Down => "down",
            Action::Left => "left",
            Action::Right => "right",
        }
    }

    /// `(d_row, d_col)` of the move.
    pub fn delta(self) -> (i32, i32) {
        match self {
            Action::Wait => (0, 0),
            Action::Up => (-1, 0),
            Action::Down => (1, 0),
            Action::Left => (0, -1),
            Action::Right => (0, 1),
        }
    }

    /// The move that goes from `from` to the 4-neighbour `to` (`Wait` when equal),
    /// or `None` when the cells are not adjacent.
    pub fn between(from: Cell, to: Cell) -> Option<Action> {
        let dr = to.row as i64 - from.row as i64;
        let dc = to.col as i64 - from.col as i64;
        match (dr, dc) {
            (0, 0) => Some(Action::Wait),
            (-1, 0) => Some(Action::Up),
            (1, 0) => Some(Action::Down),
            (0, -1) => Some(Action::Left),
            (0, 1) => Some(Action::Right),
            _ => None,
        }
    }
}

/// Anything a planner can search: a rectangle of cells, some of them blocked.
///
/// Implemented by the true [`Grid`] and by an agent's partial knowledge (where unknown
/// cells read as free, the optimistic assumption of D* Lite).
pub trait Passability {
    fn width(&self) -> u32;
    fn height(&self) -> u32;
    /// Whether the cell with flat index `idx` is blocked. `idx` is always in range.
    fn is_blocked(&self, idx: u32) -> bool;
}

/// Flat-index geometry shared by every grid-shaped structure.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Dims {
    pub width: u32,
    pub height: u32,
}

impl Dims {
    pub fn len(self) -> usize {
        self.width as usize * self.height as usize
    }
    pub fn is_empty(self) -> bool {
        self.len() == 0
    }
    pub fn idx(self, c: Cell) -> u32 {
        c.row * self.width + c.col
    }
    pub fn cell(self, idx: u32) -> Cell {
        Cell::new(idx / self.width, idx % self.width)
    }
    pub fn contains(self, c: Cell) -> bool {
        c.row < self.height && c.col < self.width
    }
    /// The cell reached from `idx` by `a`, or `None` when it leaves the rectangle.
    #[inline]
    pub fn step(self, idx: u32, a: Action) -> Option<u32> {
        let (r, c) = (idx / self.width, idx % self.width);
        match a {
            Action::Wait => Some(idx),
            Action::Up => (r > 0).then(|| idx - self.width),
            Action::Down => (r + 1 < self.height).then(|| idx + self.width),
            Action::Left => (c > 0).then(|| idx - 1),
            Action::Right => (c + 1 < self.width).then(|| idx + 1),
        }
    }
    /// The up-to-four in-bounds neighbours of `idx`, in action order (up, down, left, right).
    #[inline]
    pub fn neighbors(self, idx: u32) -> Neighbors {
        self.neighbors_at(idx, idx / self.width, idx % self.width)
    }
    /// [`Dims::neighbors`] of `idx`, whose row `r` and column `c` the caller knows.
    #[inline]
    pub fn neighbors_at(self, idx: u32, r: u32, c: u32) -> Neighbors {
        let mut n = Neighbors {
            cells: [0; 4],
            len: 0,
        };
        if r > 0 {
            n.push(idx - self.width);
        }
        if r + 1 < self.height {
            n.push(idx + self.width);
        }
        if c > 0 {
            n.push(idx - 1);
        }
        if c + 1 < self.width {
            n.push(idx + 1);
        }
        n
    }
    /// Manhattan distance between two flat indices.
    #[inline]
    pub fn manhattan(self, a: u32, b: u32) -> u32 {
        let (ar, ac) = (a / self.width, a % self.width);
        let (br, bc) = (b / self.width, b % self.width);
        ar.abs_diff(br) + ac.abs_diff(bc)
    }
}

/// Up to four neighbour indices without allocation.
#[derive(Clone, Copy, Debug)]
pub struct Neighbors {
    cells: [u32; 4],
    len: u8,
}

impl Neighbors {
    fn push(&mut self, c: u32) {
        self.cells[self.len as usize] = c;
        self.len += 1;
    }
    pub fn as_slice(&self) -> &[u32] {
        &self.cells[..self.len as usize]
    }
}

impl IntoIterator for Neighbors {
    type Item = u32;
    type IntoIter = std::iter::Take<std::array::IntoIter<u32, 4>>;
    fn into_iter(self) -> Self::IntoIter {
        self.cells.into_iter().take(self.len as usize)
    }
}

/// Marks "unreachable" in distance tables.
pub const UNREACHABLE: u32 = u32::MAX;

/// Rows of different lengths given to [`Grid::from_bool_rows`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
#[error("row {row} has {len} cells, expected {expected}")]
pub struct RaggedRows {
    pub row: usize,
    pub len: usize,
    pub expected: usize,
}

/// The true map: a rectangle of free and blocked cells.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Grid {
    dims: Dims,
    blocked: Vec<bool>,
}

impl Grid {
    /// An all-free grid. Panics never; a zero-sized grid is allowed but useless.
    pub fn new(height: u32, width: u32) -> Self {
        let dims = Dims { width, height };
        Grid {
            dims,
            blocked: vec![false; dims.len()],
        }
    }

    /// Builds a grid from rows of booleans (`true` = blocked). All rows must have one length.
    pub fn from_bool_rows(rows: &[Vec<bool>]) -> Result<Self, RaggedRows> {
        let height = rows.len() as u32;
        let width = rows.first().map_or(0, |r| r.len()) as u32;
        let mut g = Grid::new(height, width);
        for (r, row) in rows.iter().enumerate() {
            if row.len() as u32 != width {
                return Err(RaggedRows {
                    row: r,
                    len: row.len(),
                    expected: width as usize,
                });
            }
            for (c, &b) in row.iter().enumerate() {
                g.blocked[r * width as usize + c] = b;
            }
        }
        Ok(g)
    }

    pub fn dims(&self) -> Dims {
        self.dims
    }
    pub fn len(&self) -> usize {
        self.blocked.len()
    }
    pub fn is_empty(&self) -> bool {
        self.blocked.is_empty()
    }
    pub fn idx(&self, c: Cell) -> u32 {
        self.dims.idx(c)
    }
    pub fn cell(&self, idx: u32) -> Cell {
        self.dims.cell(idx)
    }
    pub fn contains(&self, c: Cell) -> bool {
        self.dims.contains(c)
    }
    /// Whether `c` is blocked; cells outside the map read as blocked.
    pub fn blocked_at(&self, c: Cell) -> bool {
        !self.contains(c) || self.blocked[self.idx(c) as usize]
    }
    pub fn set_blocked(&mut self, idx: u32, blocked: bool) {
        self.blocked[idx as usize] = blocked;
    }
    pub fn free_count(&self) -> usize {
        self.blocked.iter().filter(|b| !**b).count()
    }
    /// Fraction of blocked cells.
    pub fn density(&self) -> f64 {
        if self.is_empty() {
            0.0
        } else {
            1.0 - self.free_count() as f64 / self.len() as f64
        }
    }

    /// Labels of the 4-connected components of free cells (`UNREACHABLE` on blocked cells),
    /// numbered from 0 in row-major order of their first cell.
    pub fn components(&self) -> Vec<u32> {
        let mut label = vec![UNREACHABLE; self.len()];
        let mut next = 0;
        let mut queue = VecDeque::new();
        for s in 0..self.len() as u32 {
            if self.blocked[s as usize] || label[s as usize] != UNREACHABLE {
                continue;
            }
            label[s as usize] = next;
            queue.push_back(s);
            while let Some(u) = queue.pop_front() {
                for v in self.dims.neighbors(u) {
                    if !self.blocked[v as usize] && label[v as usize] == UNREACHABLE {
                        label[v as usize] = next;
                        queue.push_back(v);
                    }
                }
            }
            next += 1;
        }
        label
    }

    /// Rows rendered with `.` free and `@` blocked.
    pub fn to_ascii_rows(&self) -> Vec<String> {
        (0..self.dims.height)
            .map(|r| {
                (0..self.dims.width)
                    .map(|c| {
                        if self.blocked[(r * self.dims.width + c) as usize] {
                            '@'
                        } else {
                            '.'
                        }
                    })
                    .collect()
            })
            .collect()
    }
}

impl Passability for Grid {
    fn width(&self) -> u32 {
        self.dims.width
    }
    fn height(&self) -> u32 {
        self.dims.height
    }
    #[inline]
    fn is_blocked(&self, idx: u32) -> bool {
        self.blocked[idx as usize]
    }
}

/// Division by one divisor fixed in advance, without the divide instruction, for the
/// searches that turn a flat index into its row and column at every node (Lemire, Kaser
/// and Kurz, "Faster remainder by direct computation", 2019: with `m = ceil(2^64 / d)`,
/// `n / d` is the high word of `m * n` for every 32-bit `n`).
#[derive(Clone, Copy, Debug)]
pub struct FastDiv {
    d: u32,
    m: u64,
}

impl FastDiv {
    /// Division by `d` (at least 1).
    pub fn new(d: u32) -> Self {
        assert!(d > 0, "division by zero");
        FastDiv {
            d,
            // For d = 1 this wraps to 0; `quotient` then answers n itself.
            m: (u64::MAX / d as u64).wrapping_add(1),
        }
    }

    /// `n / d`.
    #[inline]
    pub fn quotient(self, n: u32) -> u32 {
        if self.d == 1 {
            return n;
        }
        ((self.m as u128 * n as u128) >> 64) as u32
    }

    /// `(n / d, n % d)`: a flat index's row and column when `d` is the width.
    #[inline]
    pub fn div_rem(self, n: u32) -> (u32, u32) {
        let q = self.quotient(n);
        (q, n - q * self.d)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fast_division_is_division() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let edges = [
            0,
            1,
            2,
            3,
            7,
            8,
            255,
            256,
            4095,
            4096,
            65535,
            65536,
            u32::MAX - 1,
            u32::MAX,
        ];
        let mut divisors: Vec<u32> = edges.iter().copied().filter(|&d| d > 0).collect();
        divisors.extend((0..200).map(|_| rng.random_range(1..=u32::MAX)));
        divisors.extend((0..200).map(|_| rng.random_range(1..5000)));
        for d in divisors {
            let f = FastDiv::new(d);
            let mut ns: Vec<u32> = edges.to_vec();
            ns.extend((0..200).map(|_| rng.random::<u32>()));
            ns.extend([d - 1, d, d.wrapping_add(1), d.wrapping_mul(3)]);
            for n in ns {
                assert_eq!(f.div_rem(n), (n / d, n % d), "{n} / {d}");
            }
        }
    }

    #[test]
    fn action_indices_and_deltas_follow_pogema() {
        assert_eq!(Action::from_index(0), Some(Action::Wait));
        assert_eq!(Action::Up.delta(), (-1, 0));
        assert_eq!(Action::Down.delta(), (1, 0));
        assert_eq!(Action::Left.delta(), (0, -1));
        assert_eq!(Action::Right.delta(), (0, 1));
        assert_eq!(Action::from_index(5), None);
        for a in Action::ALL {
            assert_eq!(Action::from_index(a.index()), Some(a));
        }
    }

    #[test]
    fn step_stays_inside_the_rectangle() {
        let d = Dims {
            width: 3,
            height: 2,
        };
        assert_eq!(d.step(0, Action::Up), None);
        assert_eq!(d.step(0, Action::Left), None);
        assert_eq!(d.step(0, Action::Right), Some(1));
        assert_eq!(d.step(0, Action::Down), Some(3));
        assert_eq!(d.step(5, Action::Right), None);
        assert_eq!(d.step(5, Action::Down), None);
        assert_eq!(d.neighbors(4).as_slice(), &[1, 3, 5]);
    }

    #[test]
    fn between_inverts_delta() {
        let c = Cell::new(5, 5);
        for a in Action::ALL {
            let (dr, dc) = a.delta();
            let to = Cell::new((5 + dr) as u32, (5 + dc) as u32);
            assert_eq!(Action::between(c, to), Some(a));
        }
        assert_eq!(Action::between(c, Cell::new(7, 5)), None);
    }

    #[test]
    fn components_split_by_walls() {
        let g = Grid::from_bool_rows(&[
            vec![false, true, false],
            vec![false, true, false],
            vec![true, true, false],
        ])
        .unwrap();
        let l = g.components();
        assert_eq!(l[0], l[3]);
        assert_ne!(l[0], l[2]);
        assert_eq!(l[2], l[8]);
        assert_eq!(l[1], UNREACHABLE);
    }
}
