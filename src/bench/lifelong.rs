//! What a lifelong (`--on-target restart`) benchmark reports, and what it needs besides a
//! finish-mode one.
//!
//! In lifelong mode every robot gets a new goal on arrival, so nobody is ever done: SR
//! and EL say nothing, and the numbers that matter are throughput (goals reached per step,
//! POGEMA's `avg_throughput`: `LifeLongAverageThroughputMetric` counts every arrival and
//! divides by `max_episode_steps`, which is the episode's length since lifelong episodes
//! run to the limit), the planning time of a step (p50, p99 and the slowest: a real
//! warehouse has a deadline per step) and memory. This file measures the step times and
//! the process's memory high-water mark and prints the lifelong table.

use super::summary::SummaryRow;

/// The process's resident-set high-water mark (`VmHWM` in `/proc/self/status`), in bytes;
/// `None` where the system has no such file.
pub fn peak_rss_bytes() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = text.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}

/// Resets the high-water mark to the current RSS (`5` into `/proc/self/clear_refs`, Linux
/// 4.0 on), so that the next [`peak_rss_bytes`] is the peak since now; false where the
/// system refuses.
pub fn reset_peak_rss() -> bool {
    std::fs::write("/proc/self/clear_refs", "5").is_ok()
}

/// The lifelong table: throughput and step times instead of SR and EL.
pub fn format_lifelong_table(rows: &[SummaryRow]) -> String {
    let mut s = format!(
        "{:<16} {:>5} {:>6} {:<12} {:>4} {:>10} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9}\n",
        "map",
        "dens",
        "agents",
        "policy",
        "eps",
        "throughput",
        "goals",
        "ms/step",
        "p50 ms",
        "p99 ms",
        "max ms",
        "peak MB"
    );
    for r in rows {
        s.push_str(&format!(
            "{:<16} {:>5.2} {:>6} {:<12} {:>4} {:>10.3} {:>9.1} {:>9.3} {:>9.3} {:>9.3} {:>9.1} {:>9}\n",
            r.map,
            r.density,
            r.agents,
            r.policy,
            r.episodes,
            r.throughput,
            r.goals_reached,
            r.plan_ms_per_step,
            r.plan_ms_p50,
            r.plan_ms_p99,
            r.plan_ms_max_step,
            match r.peak_rss_bytes {
                0 => "-".to_string(),
                b => format!("{:.1}", b as f64 / (1 << 20) as f64),
            }
        ));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_high_water_mark_is_read() {
        if let Some(b) = peak_rss_bytes() {
            assert!(b > 1 << 20, "{b}");
        }
    }
}
