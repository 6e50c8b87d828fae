//! Exact breadth-first distance tables: one search from a cell (a goal) over any
//! [`Passability`], unit edge costs, `UNREACHABLE` where there is no path. The true map's
//! tables (the simulator's lower bound, full-information PIBT and LaCAM, LoRR's task
//! check) and the swap technique's tables on an agent's view are all this search.

use crate::grid::{Passability, UNREACHABLE};
use std::collections::VecDeque;

/// Breadth-first distances from `from` on any [`Passability`] (unit edge costs).
///
/// The swap technique builds one of these per agent over its whole view whenever the view
/// has changed, which on a big floor being discovered is a fifth of a step; so the queue
/// holds rows and columns and the loop never divides.
pub fn bfs<P: Passability + ?Sized>(map: &P, from: u32) -> Vec<u32> {
    let (w, h) = (map.width(), map.height());
    let mut dist = vec![UNREACHABLE; w as usize * h as usize];
    if map.is_blocked(from) {
        return dist;
    }
    let pack = |r: u32, c: u32| (r as u64) << 32 | c as u64;
    let mut queue = VecDeque::with_capacity(64);
    dist[from as usize] = 0;
    queue.push_back(pack(from / w, from % w));
    while let Some(rc) = queue.pop_front() {
        let (r, c) = ((rc >> 32) as u32, rc as u32);
        let u = r * w + c;
        let du = dist[u as usize] + 1;
        let mut visit = |v: u32, vr: u32, vc: u32| {
            if dist[v as usize] == UNREACHABLE && !map.is_blocked(v) {
                dist[v as usize] = du;
                queue.push_back(pack(vr, vc));
            }
        };
        // The neighbours in `Dims::neighbors` order: up, down, left, right.
        if r > 0 {
            visit(u - w, r - 1, c);
        }
        if r + 1 < h {
            visit(u + w, r + 1, c);
        }
        if c > 0 {
            visit(u - 1, r, c - 1);
        }
        if c + 1 < w {
            visit(u + 1, r, c + 1);
        }
    }
    dist
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grid::Grid;

    #[test]
    fn breadth_first_distances_match_a_plain_search() {
        // The reference: the textbook search over `Dims::neighbors`.
        fn plain(g: &Grid, from: u32) -> Vec<u32> {
            let d = g.dims();
            let mut dist = vec![UNREACHABLE; d.len()];
            if g.is_blocked(from) {
                return dist;
            }
            dist[from as usize] = 0;
            let mut q = VecDeque::from([from]);
            while let Some(u) = q.pop_front() {
                for v in d.neighbors(u) {
                    if !g.is_blocked(v) && dist[v as usize] == UNREACHABLE {
                        dist[v as usize] = dist[u as usize] + 1;
                        q.push_back(v);
                    }
                }
            }
            dist
        }
        use rand::{Rng, SeedableRng};
        for seed in 0..30 {
            let (h, w) = [(1, 17), (13, 31), (24, 24), (40, 3)][seed as usize % 4];
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            let rows: Vec<Vec<bool>> = (0..h)
                .map(|_| (0..w).map(|_| rng.random_bool(0.3)).collect())
                .collect();
            let g = Grid::from_bool_rows(&rows).unwrap();
            for from in [0, g.dims().len() as u32 / 2, g.dims().len() as u32 - 1] {
                assert_eq!(bfs(&g, from), plain(&g, from), "seed {seed} from {from}");
            }
        }
    }
}
