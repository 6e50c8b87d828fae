//! D* Lite repair after k changed cells against A* from scratch, on 40x40, 128x128 and
//! 512x512 random maps (20 % obstacles); and one whole-map distance table, BFS against the
//! hybrid's contraflow search, on 40x40 and 256x256. Run: `cargo bench --bench planners`.

use chs::grid::{Grid, UNREACHABLE};
use chs::planners::{AStar, DStarLite};
use criterion::{criterion_group, criterion_main, BatchSize, BenchmarkId, Criterion};
use rand::{Rng, SeedableRng};
use std::time::Duration;

/// A map, a far start/goal pair in its largest component, and a D* Lite that has searched.
fn setup(size: u32) -> (Grid, u32, u32, DStarLite) {
    let grid = chs::maps::random_grid(size, size, 0.2, 1).unwrap();
    let inst = chs::maps::place_agents(&grid, 1, 1).unwrap();
    let d = grid.dims();
    let start = d.idx(inst.0[0]);
    let dist = chs::distance::bfs(&grid, start);
    let goal = (0..d.len() as u32)
        .filter(|&i| dist[i as usize] != UNREACHABLE)
        .max_by_key(|&i| dist[i as usize])
        .unwrap();
    let mut p = DStarLite::new(d, start, goal);
    p.compute(&grid).unwrap();
    (grid, start, goal, p)
}

/// `k` cells of the current path blocked, keeping the goal reachable.
fn changes(
    grid: &Grid,
    p: &DStarLite,
    start: u32,
    goal: u32,
    k: usize,
    seed: u64,
) -> (Grid, Vec<u32>) {
    let path = p.path(grid, usize::MAX);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut astar = AStar::default();
    loop {
        let mut g = grid.clone();
        let cells: Vec<u32> = (0..k)
            .map(|_| path[rng.random_range(1..path.len() - 1)])
            .collect();
        for &c in &cells {
            g.set_blocked(c, true);
        }
        if astar.cost_only(&g, start, goal).is_some() {
            return (g, cells);
        }
    }
}

fn replan(c: &mut Criterion) {
    let mut group = c.benchmark_group("replan");
    group
        .sample_size(20)
        .measurement_time(Duration::from_secs(3))
        .warm_up_time(Duration::from_millis(500));
    for size in [40u32, 128, 512] {
        let (grid, start, goal, planner) = setup(size);
        for k in [1usize, 4, 16] {
            let (changed, cells) = changes(&grid, &planner, start, goal, k, size as u64 + k as u64);
            group.bench_with_input(
                BenchmarkId::new(format!("dstar_repair/{size}"), k),
                &k,
                |b, _| {
                    b.iter_batched(
                        || planner.clone(),
                        |mut p| {
                            p.notify_changed(&changed, &cells);
                            p.compute(&changed)
                        },
                        BatchSize::LargeInput,
                    )
                },
            );
            group.bench_with_input(
                BenchmarkId::new(format!("astar_scratch/{size}"), k),
                &k,
                |b, _| {
                    let mut a = AStar::default();
                    b.iter(|| a.cost_only(&changed, start, goal))
                },
            );
        }
    }
    group.finish();
}

/// One table from the goal over the whole map: the swap technique's BFS and the ranking's
/// contraflow search, the latter with an empty traffic record and with a busy one (every
/// cell left in a random direction by several agents recently), and the ranking's table as
/// it is built, the contraflow distances of the disc around an agent far from its goal.
fn tables(c: &mut Criterion) {
    use chs::distance::ContraflowSearch;
    use chs::grid::Action;
    use chs::hybrid::FlowField;
    let mut group = c.benchmark_group("distance_table");
    group
        .sample_size(30)
        .measurement_time(Duration::from_secs(3))
        .warm_up_time(Duration::from_millis(300));
    for size in [40u32, 256] {
        let (grid, start, goal, _) = setup(size);
        let d = grid.dims();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2);
        let mut busy = FlowField::new(1.0, 0.95);
        for _ in 0..8 {
            let from: Vec<u32> = (0..d.len() as u32).collect();
            let moves: Vec<Action> = from
                .iter()
                .map(|_| Action::MOVES[rng.random_range(0..4)])
                .collect();
            busy.record(d, &from, &moves);
        }
        group.bench_with_input(BenchmarkId::new("bfs", size), &size, |b, _| {
            b.iter(|| chs::distance::bfs(&grid, goal))
        });
        for (name, flow) in [
            ("contraflow_empty", FlowField::new(1.0, 0.95)),
            ("contraflow_busy", busy),
        ] {
            let mut search = ContraflowSearch::default();
            let mut out = Vec::new();
            group.bench_with_input(BenchmarkId::new(name, size), &size, |b, _| {
                b.iter(|| search.run(&grid, goal, &flow, &mut out))
            });
            // What the ranking builds: the disc of radius 4 (the refresh) around an
            // agent at the far end of the map from its goal.
            let mut disc = chs::distance::Around::default();
            group.bench_with_input(
                BenchmarkId::new(format!("{name}_around_r4"), size),
                &size,
                |b, _| b.iter(|| search.around(&grid, goal, &flow, start, 4, &mut disc, None)),
            );
        }
    }
    group.finish();
}

criterion_group!(benches, replan, tables);
criterion_main!(benches);
