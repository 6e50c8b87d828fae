//! The `chs` binary on bad and good input: bad input exits non-zero with a message that
//! names the problem, never a panic.

use std::process::Command;

fn chs(args: &[&str]) -> (i32, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_chs"))
        .args(args)
        .output()
        .expect("runs");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn assert_clean_failure(args: &[&str], needle: &str) {
    let (code, _, err) = chs(args);
    assert_ne!(code, 0, "{args:?} should fail");
    assert!(
        err.contains(needle),
        "{args:?}: stderr {err:?} should mention {needle:?}"
    );
    assert!(!err.contains("panicked"), "{args:?} panicked: {err}");
}

#[test]
fn bad_input_is_refused_clearly() {
    assert_clean_failure(&["bench", "--policy", "magic"], "magic");
    assert_clean_failure(&["bench", "--density", "1.5", "--seeds", "1"], "density");
    assert_clean_failure(&["bench", "--density", "-0.1", "--seeds", "1"], "density");
    assert_clean_failure(&["bench", "--map", "/nonexistent/x.map"], "cannot read map");
    assert_clean_failure(&["bench", "--seeds", "0"], "--seeds");
    assert_clean_failure(&["bench", "--agents", "0"], "--agents");
    assert_clean_failure(&["bench", "--share-period", "0", "--seeds", "1"], "share");
    assert_clean_failure(&["bench-replan", "--density", "2"], "density");
    assert_clean_failure(&["bench", "--delay", "1", "--seeds", "1"], "--delay");
    assert_clean_failure(
        &["bench", "--freeze", "9", "--agents", "8", "--seeds", "1"],
        "--freeze",
    );
    assert_clean_failure(
        &["serve", "--cors-origin", "ops.example", "--ephemeral"],
        "http://",
    );
}

/// `--no-shield` turns conflict resolution off as a session's `shield: false` does: the
/// agents' own proposals go to the executor, conflicts and all.
#[test]
fn no_shield_turns_conflict_resolution_off() {
    let dir = std::env::temp_dir().join(format!("chs-noshield-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let conflicts = |extra: &[&str]| {
        let json = dir.join("out.json");
        let mut args = vec![
            "bench",
            "--size",
            "20",
            "--density",
            "0.15",
            "--agents",
            "48",
            "--seeds",
            "2",
            "--policy",
            "chs",
            "--max-steps",
            "60",
            "--json",
            json.to_str().unwrap(),
        ];
        args.extend_from_slice(extra);
        let (code, _, err) = chs(&args);
        assert_eq!(code, 0, "{err}");
        let v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
        v["summary"][0]["conflicts"].as_f64().unwrap()
    };
    assert_eq!(conflicts(&[]), 0.0);
    assert!(conflicts(&["--no-shield"]) > 0.0);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn malformed_map_names_the_line() {
    let dir = std::env::temp_dir().join(format!("chs-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let map = dir.join("bad.map");
    std::fs::write(&map, "type octile\nheight 2\nwidth 3\nmap\n...\n.x.\n").unwrap();
    assert_clean_failure(&["bench", "--map", map.to_str().unwrap()], "line 6");
    let good = dir.join("good.map");
    std::fs::write(&good, "type octile\nheight 2\nwidth 3\nmap\n...\n...\n").unwrap();
    let scen = dir.join("bad.scen");
    std::fs::write(&scen, "version 1\n0\tgood.map\t3\t2\t9\t0\t1\t1\t1\n").unwrap();
    assert_clean_failure(
        &[
            "bench",
            "--map",
            good.to_str().unwrap(),
            "--scen",
            scen.to_str().unwrap(),
        ],
        "line 2",
    );
}

#[test]
fn a_small_bench_runs_and_writes_json_and_charts() {
    let dir = std::env::temp_dir().join(format!("chs-cli-ok-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let json = dir.join("out.json");
    let plots = dir.join("plots");
    let (code, out, err) = chs(&[
        "bench",
        "--size",
        "16",
        "--density",
        "0.2",
        "--agents",
        "4,8",
        "--seeds",
        "3",
        "--policy",
        "dstar,pibt",
        "--json",
        json.to_str().unwrap(),
        "--plot",
        plots.to_str().unwrap(),
        "--compare-paper",
    ]);
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("dstar") && out.contains("pibt"), "{out}");
    let doc: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(doc["episodes"].as_array().unwrap().len(), 12);
    let row = &doc["summary"][0];
    for key in [
        "size",
        "density",
        "agents",
        "policy",
        "knowledge",
        "collision",
        "episodes",
        "sr",
        "sr_ci95",
        "isr",
        "el",
        "mean_arrival",
        "lower_bound",
        "conflicts",
        "traffic_cells",
        "plan_ms_per_step",
    ] {
        assert!(!row[key].is_null(), "summary row lacks {key}: {row}");
    }
    let charts: Vec<_> = std::fs::read_dir(&plots).unwrap().collect();
    assert_eq!(charts.len(), 2, "SR and EL charts");
}

#[test]
fn serve_refuses_to_start_without_what_it_needs() {
    assert_clean_failure(
        &[
            "serve",
            "--port",
            "0",
            "--ephemeral",
            "--model",
            "/nonexistent/epom.onnx",
        ],
        "cannot serve without the policy",
    );
    assert_clean_failure(
        &["serve", "--port", "0", "--ephemeral", "--max-agents", "0"],
        "--max-agents",
    );
    assert_clean_failure(
        &["serve", "--port", "0", "--ephemeral", "--log-level", "[["],
        "--log-level",
    );
    assert_clean_failure(
        &["serve", "--port", "0", "--data-dir", "/proc/chs"],
        "data directory",
    );
    assert_clean_failure(&["healthcheck", "--port", "1"], "cannot connect");
    // The cluster's flags: a lease that a late renewal would lose, an address with a path.
    assert_clean_failure(
        &["serve", "--port", "0", "--ephemeral", "--renew-ms", "2000"],
        "at most a third of --lease-ttl-ms",
    );
    assert_clean_failure(
        &[
            "serve",
            "--port",
            "0",
            "--ephemeral",
            "--advertise",
            "http://10.0.0.5:8080/v1",
        ],
        "--advertise",
    );
}

/// `--on-target restart` is judged by throughput: the lifelong table has no SR column, the
/// JSON carries throughput, the step-time quantiles and memory; a generated LoRR-style
/// warehouse and a POGEMA map with pools run the same way; bad warehouse flags are refused.
#[test]
fn a_lifelong_bench_reports_throughput() {
    let dir = std::env::temp_dir().join(format!("chs-cli-life-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let pogema = dir.join("tiny.pogema.txt");
    std::fs::write(&pogema, "@!!!!$\n@!##!$\n@!!!!$\n").unwrap();
    let pogema = pogema.to_str().unwrap().to_string();
    for (name, source) in [
        ("lorr", vec!["--lorr", "24x60", "--agents", "12"]),
        ("tiny", vec!["--map", &pogema, "--agents", "3"]),
    ] {
        let json = dir.join(format!("{name}.json"));
        let mut args = vec![
            "bench",
            "--on-target",
            "restart",
            "--collision",
            "soft",
            "--max-steps",
            "40",
            "--seeds",
            "2",
            "--policy",
            "pibt",
            "--threads",
            "1",
            "--json",
            json.to_str().unwrap(),
        ];
        args.extend_from_slice(&source);
        let (code, out, err) = chs(&args);
        assert_eq!(code, 0, "{err}");
        assert!(out.contains("throughput") && !out.contains(" SR "), "{out}");
        let doc: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
        let row = &doc["summary"][0];
        assert_eq!(row["on_target"], "restart");
        for key in [
            "plan_ms_p50",
            "plan_ms_p99",
            "plan_ms_max_step",
            "peak_rss_bytes",
        ] {
            assert!(row[key].is_number(), "summary row lacks {key}: {row}");
        }
        let (t, g) = (
            row["throughput"].as_f64().unwrap(),
            row["goals_reached"].as_f64(),
        );
        assert!(t > 0.0, "{name}: no goal reached: {row}");
        assert!(
            (t - g.unwrap() / 40.0).abs() < 1e-9,
            "throughput is goals per step"
        );
    }
    assert_clean_failure(&["bench", "--lorr", "140by500", "--seeds", "1"], "--lorr");
    assert_clean_failure(&["bench", "--lorr", "3x500", "--seeds", "1"], "too small");
    assert_clean_failure(
        &[
            "bench",
            "--lorr",
            "140x500",
            "--lorr-missing",
            "1",
            "--seeds",
            "1",
        ],
        "missing",
    );
    std::fs::remove_dir_all(&dir).ok();
}

/// Every option of `chs serve` says what it does in `--help` (nine limit flags showed only
/// their environment variable and default).
#[test]
fn every_serve_option_has_help_text() {
    let (code, out, _) = chs(&["serve", "--help"]);
    assert_eq!(code, 0);
    let lines: Vec<&str> = out.lines().collect();
    for (k, line) in lines.iter().enumerate() {
        let opt = line.trim_start();
        if !opt.starts_with("--") || opt.starts_with("--help") {
            continue;
        }
        let next = lines.get(k + 1).map(|l| l.trim()).unwrap_or("");
        let inline = opt.split_once("  ").map(|(_, t)| t.trim()).unwrap_or("");
        let text = if inline.is_empty() { next } else { inline };
        assert!(
            !text.is_empty() && !text.starts_with('[') && !text.starts_with("--"),
            "{opt} has no help text"
        );
    }
}
