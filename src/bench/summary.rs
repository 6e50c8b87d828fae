//! The summary of a benchmark: episodes grouped per cell (map, density, agents, policy)
//! and averaged, with a Wilson interval on SR and the paper's numbers beside the 40x40
//! cells; and the table `chs bench` prints from those rows.

use super::record::EpisodeRecord;
use serde::{Deserialize, Serialize};

/// The `q`-quantile (0..=1) of `v` by the nearest-rank rule; 0 for no samples.
pub fn quantile(v: &[f64], q: f64) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    let mut s = v.to_vec();
    s.sort_unstable_by(f64::total_cmp);
    let rank = (q.clamp(0.0, 1.0) * s.len() as f64).ceil() as usize;
    s[rank.clamp(1, s.len()) - 1]
}

/// The paper's numbers for one cell (40x40 table only).
#[derive(Clone, Copy, Debug, Serialize, Deserialize, PartialEq)]
pub struct PaperCell {
    pub chs_sr: f64,
    pub chs_el: f64,
    pub scrimp_sr: f64,
    pub scrimp_el: f64,
    pub dhc_sr: f64,
    pub dhc_el: f64,
}

/// One summary row in `--json` output (and one line of the printed table).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct SummaryRow {
    pub map: String,
    pub size: u32,
    pub density: f64,
    pub agents: usize,
    pub policy: String,
    pub label: String,
    pub knowledge: String,
    pub collision: String,
    pub episodes: usize,
    pub sr: f64,
    pub sr_ci95: [f64; 2],
    pub isr: f64,
    pub el: f64,
    pub mean_arrival: f64,
    pub makespan: f64,
    pub lower_bound: f64,
    pub conflicts: f64,
    /// Mean pairs of robots that moved into one cell (`simultaneous` execution only).
    #[serde(default)]
    pub collisions: f64,
    /// Mean moves not carried out because the robot failed to move (`--delay`, `--freeze`).
    #[serde(default)]
    pub failed_moves: f64,
    /// Mean goals reached per step (the lifelong metric).
    #[serde(default)]
    pub throughput: f64,
    pub blocked_moves: f64,
    pub obstacle_bumps: f64,
    pub traffic_cells: f64,
    pub traffic_bytes: f64,
    pub full_sync_bytes: f64,
    pub expansions_per_step: f64,
    pub plan_ms_per_step: f64,
    pub plan_ms_max_step: f64,
    /// POGEMA's `on_target` of the cell's episodes.
    #[serde(default = "finish")]
    pub on_target: String,
    /// Mean goals reached per episode.
    #[serde(default)]
    pub goals_reached: f64,
    /// Median and 99th percentile (nearest rank) of the planning time per step, over every
    /// step of the cell's episodes.
    #[serde(default)]
    pub plan_ms_p50: f64,
    #[serde(default)]
    pub plan_ms_p99: f64,
    /// The largest resident-set high-water mark of the cell's episodes (see
    /// [`EpisodeRecord::peak_rss_bytes`]); 0 where unknown.
    #[serde(default)]
    pub peak_rss_bytes: u64,
    /// True when every episode's high-water mark was its own (one worker thread).
    #[serde(default)]
    pub peak_rss_per_episode: bool,
    /// The largest memory estimate of the policy's own tables and maps.
    #[serde(default)]
    pub memory_bytes: u64,
    /// `--step-budget-ms`: the fallbacks of the cell's episodes, summed (left out without
    /// a budget).
    #[serde(default, skip_serializing_if = "super::record::no_budget")]
    pub fallbacks: crate::fleet::Fallbacks,
    pub paper: Option<PaperCell>,
}

fn finish() -> String {
    "finish".into()
}

/// Wilson score interval for a proportion at 95 %.
pub fn wilson95(successes: usize, n: usize) -> [f64; 2] {
    if n == 0 {
        return [0.0, 1.0];
    }
    let z = 1.959_963_984_540_054_f64;
    let (n, p) = (n as f64, successes as f64 / n as f64);
    let denom = 1.0 + z * z / n;
    let centre = (p + z * z / (2.0 * n)) / denom;
    let half = z * (p * (1.0 - p) / n + z * z / (4.0 * n * n)).sqrt() / denom;
    [(centre - half).max(0.0), (centre + half).min(1.0)]
}

/// Groups records by (map, density, agents, policy) and averages them.
pub fn summarise(records: &[EpisodeRecord]) -> Vec<SummaryRow> {
    let mut rows: Vec<SummaryRow> = Vec::new();
    let mut groups: Vec<(String, u64, usize, String, Vec<&EpisodeRecord>)> = Vec::new();
    for r in records {
        let key = (
            r.map.clone(),
            r.density.to_bits(),
            r.agents,
            r.policy.clone(),
        );
        match groups
            .iter_mut()
            .find(|g| (g.0.clone(), g.1, g.2, g.3.clone()) == key)
        {
            Some(g) => g.4.push(r),
            None => groups.push((key.0, key.1, key.2, key.3, vec![r])),
        }
    }
    for (_, _, _, _, g) in groups {
        let n = g.len() as f64;
        let mean = |f: &dyn Fn(&EpisodeRecord) -> f64| g.iter().map(|r| f(r)).sum::<f64>() / n;
        let first = g[0];
        let successes = g.iter().filter(|r| r.metrics.csr >= 1.0).count();
        let total_steps: f64 = g.iter().map(|r| r.steps as f64).sum();
        rows.push(SummaryRow {
            map: first.map.clone(),
            size: first.size,
            density: first.density,
            agents: first.agents,
            policy: first.policy.clone(),
            label: first.label.clone(),
            knowledge: first.knowledge.clone(),
            collision: first.collision.clone(),
            episodes: g.len(),
            sr: successes as f64 / n,
            sr_ci95: wilson95(successes, g.len()),
            isr: mean(&|r| r.metrics.isr),
            el: mean(&|r| r.metrics.el as f64),
            mean_arrival: mean(&|r| r.metrics.mean_arrival),
            makespan: mean(&|r| r.metrics.makespan as f64),
            lower_bound: mean(&|r| r.metrics.lower_bound as f64),
            conflicts: mean(&|r| r.metrics.conflicts as f64),
            collisions: mean(&|r| r.metrics.collisions as f64),
            failed_moves: mean(&|r| r.metrics.failed_moves as f64),
            throughput: mean(&|r| r.metrics.throughput),
            blocked_moves: mean(&|r| r.metrics.blocked_moves as f64),
            obstacle_bumps: mean(&|r| r.metrics.obstacle_bumps as f64),
            traffic_cells: mean(&|r| r.traffic.cells_sent as f64),
            traffic_bytes: mean(&|r| r.traffic.bytes_sent as f64),
            full_sync_bytes: mean(&|r| r.traffic.full_sync_bytes as f64),
            expansions_per_step: g.iter().map(|r| r.expansions as f64).sum::<f64>()
                / total_steps.max(1.0),
            plan_ms_per_step: g
                .iter()
                .map(|r| r.plan_ms_per_step * r.steps as f64)
                .sum::<f64>()
                / total_steps.max(1.0),
            plan_ms_max_step: g.iter().map(|r| r.plan_ms_max_step).fold(0.0, f64::max),
            on_target: first.on_target.clone(),
            goals_reached: mean(&|r| r.metrics.goals_reached as f64),
            plan_ms_p50: pooled(&g, 0.5),
            plan_ms_p99: pooled(&g, 0.99),
            peak_rss_bytes: g.iter().map(|r| r.peak_rss_bytes).max().unwrap_or(0),
            peak_rss_per_episode: g.iter().all(|r| r.peak_rss_per_episode),
            memory_bytes: g.iter().map(|r| r.memory_bytes).max().unwrap_or(0),
            fallbacks: g.iter().fold(Default::default(), |mut sum, r| {
                sum.add(&r.fallbacks);
                sum
            }),
            paper: if first.map.starts_with("random-") {
                paper_cell(first.size, first.density, first.agents)
            } else {
                None
            },
        });
    }
    rows
}

/// The `q`-quantile of every step's planning time in `g`; where the records carry no step
/// times (read back from JSON), the mean of their own quantiles.
fn pooled(g: &[&EpisodeRecord], q: f64) -> f64 {
    let all: Vec<f64> = g.iter().flat_map(|r| r.step_ms.iter().copied()).collect();
    if !all.is_empty() {
        return quantile(&all, q);
    }
    let own = |r: &&EpisodeRecord| {
        if q < 0.75 {
            r.plan_ms_p50
        } else {
            r.plan_ms_p99
        }
    };
    g.iter().map(own).sum::<f64>() / g.len().max(1) as f64
}

/// The paper's 40x40 table, `[density 0, 0.15, 0.3][CHS, SCRIMP, DHC][8 .. 128 agents]`
/// = (SR, EL).
#[rustfmt::skip]
const PAPER_40: [[[(f64, f64); 5]; 3]; 3] = [
    [
        [(1.0, 45.50), (1.0, 52.73), (1.0, 58.09), (1.0, 64.07), (1.0, 69.13)],
        [(1.0, 45.44), (1.0, 50.71), (1.0, 55.83), (1.0, 60.79), (1.0, 67.82)],
        [(1.0, 47.76), (1.0, 56.14), (1.0, 59.62), (1.0, 64.36), (1.0, 68.87)],
    ],
    [
        [(1.0, 50.34), (1.0, 55.21), (1.0, 61.74), (1.0, 68.40), (0.98, 85.85)],
        [(1.0, 47.74), (1.0, 52.70), (1.0, 58.33), (1.0, 64.00), (1.0, 74.11)],
        [(0.99, 59.36), (1.0, 61.92), (0.99, 70.17), (1.0, 72.67), (0.99, 85.24)],
    ],
    [
        [(1.0, 85.04), (0.99, 95.86), (0.97, 105.19), (0.99, 131.70), (0.94, 207.51)],
        [(1.0, 55.57), (1.0, 62.08), (1.0, 71.95), (0.94, 112.83), (0.51, 235.94)],
        [(0.99, 64.37), (0.99, 73.11), (1.0, 83.80), (0.96, 127.63), (0.76, 221.88)],
    ],
];

/// The paper's 40x40 table (SR, EL) for CHS, SCRIMP and DHC.
pub fn paper_cell(size: u32, density: f64, agents: usize) -> Option<PaperCell> {
    if size != 40 {
        return None;
    }
    let col = [8, 16, 32, 64, 128].iter().position(|&a| a == agents)?;
    let d = [0.0, 0.15, 0.30]
        .iter()
        .position(|&x| (x - density).abs() < 1e-9)?;
    let t = &PAPER_40[d];
    Some(PaperCell {
        chs_sr: t[0][col].0,
        chs_el: t[0][col].1,
        scrimp_sr: t[1][col].0,
        scrimp_el: t[1][col].1,
        dhc_sr: t[2][col].0,
        dhc_el: t[2][col].1,
    })
}

/// The printed table.
/// One line per cell that ran under `--step-budget-ms`: how often the budget cut a step
/// and what it fell back to (empty without a budget).
pub fn format_fallbacks(rows: &[SummaryRow]) -> String {
    let mut out = String::new();
    for r in rows.iter().filter(|r| r.fallbacks.budgeted_steps > 0) {
        let f = &r.fallbacks;
        out += &format!(
            "step budget, {} {} agents: {} of {} steps cut; agent-steps on the last plan {}, \
             before a first search {}, without the network {}; flow tables postponed {}, \
             swap tests skipped {}\n",
            r.label,
            r.agents,
            f.cut_steps,
            f.budgeted_steps,
            f.kept_plan,
            f.no_plan,
            f.no_network,
            f.flow_postponed,
            f.swap_skipped
        );
    }
    out
}

pub fn format_table(rows: &[SummaryRow], compare_paper: bool) -> String {
    let mut s = format!(
        "{:<16} {:>5} {:>6} {:<12} {:>4} {:>5} {:>13} {:>6} {:>7} {:>7} {:>6} {:>9} {:>10} {:>9}",
        "map",
        "dens",
        "agents",
        "policy",
        "eps",
        "SR",
        "SR 95% CI",
        "ISR",
        "el",
        "mean_ar",
        "LB",
        "conflicts",
        "traffic",
        "ms/step"
    );
    if compare_paper {
        s.push_str(&format!(
            " {:>13} {:>13} {:>13}",
            "paper CHS", "SCRIMP", "DHC"
        ));
    }
    s.push('\n');
    for r in rows {
        s.push_str(&format!(
            "{:<16} {:>5.2} {:>6} {:<12} {:>4} {:>5.2} {:>13} {:>6.3} {:>7.2} {:>7.2} {:>6.1} {:>9.1} {:>10.0} {:>9.3}",
            r.map,
            r.density,
            r.agents,
            r.policy,
            r.episodes,
            r.sr,
            format!("[{:.2}, {:.2}]", r.sr_ci95[0], r.sr_ci95[1]),
            r.isr,
            r.el,
            r.mean_arrival,
            r.lower_bound,
            r.conflicts,
            r.traffic_cells,
            r.plan_ms_per_step
        ));
        if compare_paper {
            match r.paper {
                Some(p) => s.push_str(&format!(
                    " {:>13} {:>13} {:>13}",
                    format!("{:.2}/{:.1}", p.chs_sr, p.chs_el),
                    format!("{:.2}/{:.1}", p.scrimp_sr, p.scrimp_el),
                    format!("{:.2}/{:.1}", p.dhc_sr, p.dhc_el)
                )),
                None => s.push_str(&format!(" {:>13} {:>13} {:>13}", "-", "-", "-")),
            }
        }
        s.push('\n');
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_rank_quantiles() {
        let v: Vec<f64> = (1..=100).rev().map(f64::from).collect();
        assert_eq!(quantile(&v, 0.5), 50.0);
        assert_eq!(quantile(&v, 0.99), 99.0);
        assert_eq!(quantile(&v, 1.0), 100.0);
        assert_eq!(quantile(&v, 0.0), 1.0);
        assert_eq!(quantile(&[3.0], 0.99), 3.0);
        assert_eq!(quantile(&[], 0.5), 0.0);
    }

    #[test]
    fn wilson_interval() {
        let [lo, hi] = wilson95(100, 100);
        assert!(lo > 0.96 && hi == 1.0);
        let [lo, hi] = wilson95(50, 100);
        assert!((lo - 0.404).abs() < 0.01 && (hi - 0.596).abs() < 0.01);
    }

    #[test]
    fn paper_numbers_are_looked_up() {
        let p = paper_cell(40, 0.3, 128).unwrap();
        assert_eq!((p.chs_sr, p.chs_el), (0.94, 207.51));
        assert_eq!(p.scrimp_sr, 0.51);
        assert!(paper_cell(20, 0.3, 128).is_none());
        assert!(paper_cell(40, 0.2, 128).is_none());
    }
}
