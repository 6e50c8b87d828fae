//! The layer order of `src/lib.rs`, enforced: every `crate::` path in a library source file
//! must name its own module or a module of a lower layer, and the engine's layers must not
//! name the server's crates (axum, tokio, redb, ...) nor ONNX Runtime outside
//! `learned::onnx`. The table is read from the ```text block of `src/lib.rs`'s "Layers"
//! section, so that the documentation and the check cannot drift apart.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The server's crates and the command line's, which no engine layer may name.
const SERVER_CRATES: &[&str] = &[
    "axum",
    "tokio",
    "redb",
    "hyper",
    "hyper_util",
    "tower",
    "tower_http",
    "utoipa",
    "uuid",
    "bincode",
    "sha2",
    "chs_api",
    "tracing_subscriber",
    "indicatif",
];

/// The highest engine layer: `session` and `http` sit above it.
const ENGINE_TOP: &str = "plot";

/// `module -> layer` from the lib.rs table.
fn layers(lib: &str) -> BTreeMap<String, usize> {
    let section = lib
        .split("//! ## Layers")
        .nth(1)
        .expect("src/lib.rs has a '## Layers' section");
    let block = section
        .split("//! ```text")
        .nth(1)
        .and_then(|b| b.split("//! ```").next())
        .expect("the Layers section has a ```text block");
    let mut out = BTreeMap::new();
    for line in block.lines() {
        let line = line.trim_start_matches("//!").trim();
        let Some(rest) = line.strip_prefix("layer ") else {
            continue;
        };
        let (n, mods) = rest.split_once(':').expect("'layer N: modules'");
        let n: usize = n.trim().parse().expect("a layer number");
        for m in mods.split_whitespace() {
            assert!(out.insert(m.to_string(), n).is_none(), "{m} listed twice");
        }
    }
    out
}

/// The code of a file without its comments (doc links are not dependencies).
fn code_of(src: &str) -> String {
    src.lines()
        .map(|l| {
            let t = l.trim_start();
            if t.starts_with("//") {
                ""
            } else {
                l.split(" // ").next().unwrap_or(l)
            }
        })
        .collect::<Vec<_>>()
        .join("\n")
}

/// Every module named after `crate::` (plain paths and `use crate::{a, b::c}` groups).
fn crate_refs(code: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut rest = code;
    while let Some(i) = rest.find("crate::") {
        let before = rest[..i].chars().last();
        rest = &rest[i + "crate::".len()..];
        if before.is_some_and(|c| c.is_alphanumeric() || c == '_') {
            continue; // e.g. `my_crate::`
        }
        if let Some(group) = rest.strip_prefix('{') {
            // Top-level names of the group: split on commas at brace depth 0.
            let mut depth = 0;
            let mut item = String::new();
            for c in group.chars() {
                match c {
                    '{' => depth += 1,
                    '}' if depth == 0 => break,
                    '}' => depth -= 1,
                    ',' if depth == 0 => {
                        out.push(first_segment(&item));
                        item.clear();
                        continue;
                    }
                    _ => {}
                }
                item.push(c);
            }
            if !item.trim().is_empty() {
                out.push(first_segment(&item));
            }
        } else {
            out.push(first_segment(rest));
        }
    }
    out.retain(|m| !m.is_empty() && m != "self");
    out
}

fn first_segment(s: &str) -> String {
    s.trim()
        .chars()
        .take_while(|c| c.is_alphanumeric() || *c == '_')
        .collect()
}

/// The top-level module a library file belongs to (`src/fleet/dstar_policy.rs` -> `fleet`).
fn module_of(rel: &Path) -> Option<String> {
    let first = rel.components().next()?.as_os_str().to_str()?.to_string();
    let m = first.trim_end_matches(".rs").to_string();
    (m != "lib" && m != "main" && m != "cli").then_some(m)
}

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            rust_files(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

/// The violations of one file: `(what it names, why that is refused)`.
fn violations(table: &BTreeMap<String, usize>, module: &str, rel: &Path, src: &str) -> Vec<String> {
    let own = *table
        .get(module)
        .unwrap_or_else(|| panic!("module {module} is not in src/lib.rs's layer table"));
    let engine_top = table[ENGINE_TOP];
    let code = code_of(src);
    let mut out = Vec::new();
    for m in crate_refs(&code) {
        match table.get(&m) {
            None => out.push(format!("crate::{m}: not a module of the layer table")),
            Some(&l) if m != module && l >= own => out.push(format!(
                "crate::{m} (layer {l}) from {module} (layer {own}): imports must point down"
            )),
            _ => {}
        }
    }
    if own <= engine_top {
        for krate in SERVER_CRATES {
            if code.contains(&format!("{krate}::")) || code.contains(&format!("use {krate}")) {
                out.push(format!("{krate}: a server crate in the engine"));
            }
        }
        let onnx = rel == Path::new("learned/onnx.rs");
        if !onnx && (code.contains("ort::") || code.contains("use ort")) {
            out.push("ort: ONNX Runtime outside learned::onnx".into());
        }
        let clap_uses = code.matches("clap::").count();
        let clap_derives = code.matches("derive(clap::ValueEnum)").count();
        if clap_uses != clap_derives {
            out.push("clap: only `cfg_attr(feature = \"clap\", derive(clap::ValueEnum))`".into());
        }
    }
    out
}

#[test]
fn imports_follow_the_layer_order_of_lib_rs() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let lib = std::fs::read_to_string(root.join("src/lib.rs")).unwrap();
    let table = layers(&lib);
    let mut files = Vec::new();
    rust_files(&root.join("src"), &mut files);
    let mut problems = Vec::new();
    let mut checked = 0;
    for f in &files {
        let rel = f.strip_prefix(root.join("src")).unwrap();
        let Some(module) = module_of(rel) else {
            continue;
        };
        checked += 1;
        let src = std::fs::read_to_string(f).unwrap();
        for v in violations(&table, &module, rel, &src) {
            problems.push(format!("src/{}: {v}", rel.display()));
        }
    }
    assert!(checked > 40, "only {checked} files checked");
    assert!(problems.is_empty(), "{}", problems.join("\n"));
}

#[test]
fn every_module_of_lib_rs_is_in_the_table() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let lib = std::fs::read_to_string(root.join("src/lib.rs")).unwrap();
    let table = layers(&lib);
    for line in lib.lines() {
        if let Some(m) = line.trim().strip_prefix("pub mod ") {
            let m = m.trim_end_matches(';');
            assert!(
                table.contains_key(m),
                "pub mod {m} has no layer in src/lib.rs"
            );
        }
    }
}

/// The checker itself catches what it must (so that a pass means something).
#[test]
fn the_checker_refuses_upward_and_server_imports() {
    let table = layers(
        "//! ## Layers\n//! ```text\n//! layer 0: grid\n//! layer 1: sim\n//! layer 2: plot\n\
         //! layer 3: session\n//! ```\n",
    );
    let up = "use crate::sim::Env;\nfn f() { crate::session::x(); }\n";
    let v = violations(&table, "grid", Path::new("grid.rs"), up);
    assert_eq!(v.len(), 2, "{v:?}");
    let group = "use crate::{grid::Cell, sim::{Env, FleetObs}, plot::Chart};\n";
    assert_eq!(crate_refs(group), ["grid", "sim", "plot"]);
    assert_eq!(
        violations(&table, "sim", Path::new("sim/mod.rs"), group),
        ["crate::plot (layer 2) from sim (layer 1): imports must point down"]
    );
    let server = "use tokio::sync::broadcast;\n#[derive(clap::Parser)] struct A;\n";
    assert_eq!(
        violations(&table, "sim", Path::new("sim/mod.rs"), server).len(),
        2
    );
    let ort = "use ort::session::Session;\n";
    assert_eq!(
        violations(&table, "plot", Path::new("plot.rs"), ort).len(),
        1
    );
    let comment = "//! See [`crate::session`].\nuse crate::grid::Cell; // crate::session\n";
    assert!(violations(&table, "sim", Path::new("sim/mod.rs"), comment).is_empty());
    let fine = "use crate::grid::Cell;\n#[cfg_attr(feature = \"clap\", derive(clap::ValueEnum))]\n";
    assert!(violations(&table, "sim", Path::new("sim/mod.rs"), fine).is_empty());
}
