//! `chs bench --lorr-instance`: the flags of a League of Robot Runners run, turned into
//! the engine's [`chs::bench::LorrBench`]; this file runs the instances one after another
//! (one thread, so that step times are the machine's), prints the table and writes the
//! summary JSON and, when asked, the competition's output JSON of each run.

use super::files::write_json;
use chs::bench::{self, LorrBench, LorrResult};
use std::path::{Path, PathBuf};

/// What `chs bench` hands over for a LoRR run.
pub struct LorrArgs {
    pub instances: Vec<PathBuf>,
    pub steps: Option<u32>,
    pub tick_ms: f64,
    /// The competition's output JSON: a file for one instance, a folder for several.
    pub output: Option<PathBuf>,
    pub json: Option<PathBuf>,
    pub bench: LorrBench,
}

pub fn run(a: LorrArgs) -> Result<(), String> {
    if !(a.tick_ms.is_finite() && a.tick_ms > 0.0) {
        return Err(format!(
            "--lorr-tick-ms must be a positive number of milliseconds, got {}",
            a.tick_ms
        ));
    }
    // Every instance is read and checked before the first one runs.
    let mut setups = Vec::with_capacity(a.instances.len());
    for p in &a.instances {
        setups.push(bench::lorr_setup(p, a.steps).map_err(|e| e.to_string())?);
    }
    let mut rows: Vec<LorrResult> = Vec::with_capacity(setups.len());
    for (p, setup) in a.instances.iter().zip(setups) {
        eprintln!(
            "== {} ({} robots, {} steps)",
            p.display(),
            setup.inst.starts.len(),
            setup.steps
        );
        let b = LorrBench {
            instance: p.clone(),
            tick_ms: a.tick_ms,
            record: a.output.is_some(),
            ..a.bench.clone()
        };
        bench::reset_peak_rss();
        let mut r = bench::run_lorr(&b, setup).map_err(|e| e.to_string())?;
        if let (Some(out), Some(log)) = (&a.output, r.log.take()) {
            let path = output_path(out, &r.instance, a.instances.len());
            write_compact(&path, &log.to_json())?;
            eprintln!("wrote {}", path.display());
        }
        rows.push(r);
    }
    print!("{}", bench::format_lorr_table(&rows));
    if let Some(path) = &a.json {
        let doc = serde_json::json!({
            "command": std::env::args().collect::<Vec<_>>().join(" "),
            "motion": rows.first().map(|r| r.motion.clone()),
            "lorr": rows,
        });
        write_json(path, &doc)?;
    }
    Ok(())
}

fn output_path(out: &Path, name: &str, instances: usize) -> PathBuf {
    if instances > 1 || out.is_dir() {
        out.join(format!("{name}-output.json"))
    } else {
        out.to_path_buf()
    }
}

/// The output JSON without indentation (a 10,000-robot run's paths are large), its folder
/// made first (`--lorr-output DIR` with several instances names a folder that may not exist).
fn write_compact(path: &Path, value: &serde_json::Value) -> Result<(), String> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)
            .map_err(|e| format!("cannot create the folder {}: {e}", dir.display()))?;
    }
    let f =
        std::fs::File::create(path).map_err(|e| format!("cannot write {}: {e}", path.display()))?;
    serde_json::to_writer(std::io::BufWriter::new(f), value)
        .map_err(|e| format!("cannot write {}: {e}", path.display()))
}
