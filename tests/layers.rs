//! The layer order of `src/lib.rs`, enforced: every `crate::` path in a library source file
//! must name its own module or a module of a lower layer, and the engine's layers must not
//! name the server's crates (axum, tokio, redb, ...) nor ONNX Runtime outside
//! `learned::onnx`. The table is read from the ```text block of `src/lib.rs`'s "Layers"
//! section, so that the documentation and the check cannot drift apart.
//!
//! Below that, inside the modules: no two files of `src/` import each other, directly or
//! in a loop (the file-level import graph, `no_two_files_import_each_other`).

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

// ---------------------------------------------------------------------------------------
// No two files import each other, directly or in a loop.
//
// The layer table above orders the top-level modules; inside a module, files could still
// lean on each other in a circle (`a.rs` names `b.rs`'s items and `b.rs` names `a.rs`'s).
// This builds the file-level import graph of `src/` and fails naming each circle. A file
// imports another when one of its paths (`crate::a::b::X`, `super::x::Y`, `self::x`, or
// `x::Y` naming a child module `x`) resolves to that file's module: the path is followed
// through the module tree for as long as its segments name modules, and the last module
// reached is the file imported (`crate::session::Session` imports `session/mod.rs`, the
// module that names it, re-export or not). A `mod.rs` is its folder's module, so its
// `pub use` re-exports count as imports; `mod x;` declarations do not.

/// `src` without comments, and with the contents of string and character literals blanked
/// (so that neither a doc link nor a format string reads as a path). Lines are kept.
fn stripped(src: &str) -> String {
    let c: Vec<char> = src.chars().collect();
    let mut out = String::with_capacity(src.len());
    let ident = |ch: char| ch.is_alphanumeric() || ch == '_';
    let mut i = 0;
    while i < c.len() {
        let prev_ident = i > 0 && ident(c[i - 1]);
        i = if c[i] == '/' && c.get(i + 1) == Some(&'/') {
            i + c[i..].iter().take_while(|&&ch| ch != '\n').count()
        } else if c[i] == '/' && c.get(i + 1) == Some(&'*') {
            block_comment(&c, i, &mut out)
        } else if let Some((open, hashes)) = raw_string_at(&c, i).filter(|_| !prev_ident) {
            raw_string(&c, i, open, hashes, &mut out)
        } else if c[i] == '"' {
            string(&c, i, &mut out)
        } else if c[i] == '\'' && !prev_ident {
            char_or_lifetime(&c, i, &mut out)
        } else {
            out.push(c[i]);
            i + 1
        };
    }
    // Visibility scopes (`pub(in crate::session)`) name a module without importing it.
    while let Some(k) = out.find("pub(in ") {
        let end = out[k..].find(')').map_or(out.len(), |e| k + e + 1);
        out.replace_range(k..end, &" ".repeat(end - k));
    }
    out
}

/// A newline stays a newline, anything else in a literal or comment becomes a space.
fn blank(ch: char) -> char {
    if ch == '\n' {
        '\n'
    } else {
        ' '
    }
}

/// A block comment (nested ones too) from `c[i]`, blanked; returns where it ends.
fn block_comment(c: &[char], mut i: usize, out: &mut String) -> usize {
    let mut depth = 0;
    while i < c.len() {
        if c[i] == '/' && c.get(i + 1) == Some(&'*') {
            depth += 1;
            i += 2;
        } else if c[i] == '*' && c.get(i + 1) == Some(&'/') {
            depth -= 1;
            i += 2;
            if depth == 0 {
                break;
            }
        } else {
            out.push(blank(c[i]));
            i += 1;
        }
    }
    i
}

/// Whether a raw string (`r"..."`, `r#"..."#`, `br"..."`) starts at `c[i]`: the length of
/// its opening before the hashes, and the number of hashes.
fn raw_string_at(c: &[char], i: usize) -> Option<(usize, usize)> {
    let open = match (c[i], c.get(i + 1)) {
        ('r', _) => 1,
        ('b', Some('r')) => 2,
        _ => return None,
    };
    let hashes = c[i + open..].iter().take_while(|&&h| h == '#').count();
    (c.get(i + open + hashes) == Some(&'"')).then_some((open, hashes))
}

/// A raw string from `c[i]`, its contents blanked; it ends at a quote and as many hashes.
fn raw_string(c: &[char], i: usize, open: usize, hashes: usize, out: &mut String) -> usize {
    out.extend(&c[i..i + open + hashes + 1]);
    let mut i = i + open + hashes + 1;
    while i < c.len() {
        let closes = c[i + 1..]
            .iter()
            .take(hashes)
            .filter(|&&h| h == '#')
            .count()
            == hashes;
        if c[i] == '"' && closes {
            break;
        }
        out.push(blank(c[i]));
        i += 1;
    }
    out.push('"');
    i + 1
}

/// A string literal from `c[i]` (its opening quote), contents blanked, escapes skipped.
fn string(c: &[char], i: usize, out: &mut String) -> usize {
    out.push('"');
    let mut i = i + 1;
    while i < c.len() && c[i] != '"' {
        if c[i] == '\\' {
            out.push(' ');
            i += 1;
        }
        if i < c.len() {
            out.push(blank(c[i]));
        }
        i += 1;
    }
    out.push('"');
    i + 1
}

/// A character literal (`'x'`, `'\n'`, `'\u{..}'`), blanked, or a lifetime (`'a`), which
/// stays; from `c[i]`, the quote.
fn char_or_lifetime(c: &[char], i: usize, out: &mut String) -> usize {
    let end = if c.get(i + 1) == Some(&'\\') {
        c[i + 2..]
            .iter()
            .position(|&q| q == '\'')
            .map(|p| i + 2 + p)
    } else {
        (c.get(i + 2) == Some(&'\'')).then_some(i + 2)
    };
    match end {
        Some(e) => {
            out.push_str("' '");
            e + 1
        }
        None => {
            out.push('\'');
            i + 1
        }
    }
}

/// One module of the tree: the file it is written in (an inline `mod x { .. }` is written
/// in its parent's file) and its child modules.
#[derive(Default)]
struct Module {
    file: String,
    children: Vec<String>,
}

/// Module path (crate first: `lib` or `bin`) -> module.
type Tree = BTreeMap<Vec<String>, Module>;

/// The `mod` items of stripped code: `(name, Some(body range) for an inline module)`,
/// top level only.
fn mod_items(code: &str) -> Vec<(String, Option<(usize, usize)>)> {
    let b = code.as_bytes();
    let word = |c: u8| c.is_ascii_alphanumeric() || c == b'_';
    let mut out = Vec::new();
    let (mut depth, mut i) = (0usize, 0usize);
    while i < b.len() {
        match b[i] {
            b'{' => depth += 1,
            b'}' => depth = depth.saturating_sub(1),
            b'm' if depth == 0 && code[i..].starts_with("mod ") && (i == 0 || !word(b[i - 1])) => {
                let rest = &code[i + 4..];
                let name: String = rest
                    .trim_start()
                    .chars()
                    .take_while(|c| c.is_alphanumeric() || *c == '_')
                    .collect();
                let after = rest.trim_start()[name.len()..].trim_start();
                let at = code.len() - after.len();
                if after.starts_with(';') {
                    out.push((name, None));
                    i = at + 1;
                    continue;
                }
                if after.starts_with('{') {
                    // The matching brace closes the inline module.
                    let mut d = 0;
                    let mut end = at;
                    for (k, &ch) in b.iter().enumerate().skip(at) {
                        match ch {
                            b'{' => d += 1,
                            b'}' => {
                                d -= 1;
                                if d == 0 {
                                    end = k;
                                    break;
                                }
                            }
                            _ => {}
                        }
                    }
                    out.push((name, Some((at + 1, end))));
                    i = end + 1;
                    continue;
                }
            }
            _ => {}
        }
        i += 1;
    }
    out
}

/// The module tree from a crate root (`lib.rs`, `main.rs`), following `mod` items to their
/// files, with every file's stripped code.
fn build_tree(
    src: &Path,
    root: &str,
    krate: &str,
    tree: &mut Tree,
    codes: &mut BTreeMap<String, String>,
) {
    fn add(
        src: &Path,
        rel: &str,
        dir: &Path,
        path: Vec<String>,
        code: &str,
        tree: &mut Tree,
        codes: &mut BTreeMap<String, String>,
    ) {
        tree.entry(path.clone()).or_default().file = rel.to_string();
        for (name, inline) in mod_items(code) {
            tree.get_mut(&path).unwrap().children.push(name.clone());
            let mut child = path.clone();
            child.push(name.clone());
            match inline {
                Some((a, b)) => add(src, rel, &dir.join(&name), child, &code[a..b], tree, codes),
                None => {
                    let flat = dir.join(format!("{name}.rs"));
                    let (file, sub) = if src.join(&flat).exists() {
                        (flat, dir.join(&name))
                    } else {
                        (dir.join(&name).join("mod.rs"), dir.join(&name))
                    };
                    let text = std::fs::read_to_string(src.join(&file))
                        .unwrap_or_else(|e| panic!("src/{}: {e}", file.display()));
                    let child_rel = file.display().to_string();
                    let child_code = stripped(&text);
                    codes.insert(child_rel.clone(), child_code.clone());
                    add(src, &child_rel, &sub, child, &child_code, tree, codes);
                }
            }
        }
    }
    let text = std::fs::read_to_string(src.join(root)).unwrap();
    let code = stripped(&text);
    codes.insert(root.to_string(), code.clone());
    add(
        src,
        root,
        Path::new(""),
        vec![krate.to_string()],
        &code,
        tree,
        codes,
    );
}

/// A path's segments from `code[at..]`, expanded over `{ .. }` groups:
/// `super::{a::B, c}` -> `[[super, a, B], [super, c]]`. Returns the paths and where the
/// path ends.
fn path_at(code: &str, at: usize) -> (Vec<Vec<String>>, usize) {
    let b = code.as_bytes();
    let word = |c: u8| c.is_ascii_alphanumeric() || c == b'_';
    let skip_ws = |mut i: usize| {
        while i < b.len() && b[i].is_ascii_whitespace() {
            i += 1;
        }
        i
    };
    let mut segs = Vec::new();
    let mut i = at;
    loop {
        i = skip_ws(i);
        if i < b.len() && b[i] == b'{' {
            // A group: each comma-separated item is a path of its own.
            let mut out = Vec::new();
            i += 1;
            loop {
                i = skip_ws(i);
                if i >= b.len() || b[i] == b'}' {
                    return (out, i + 1);
                }
                if b[i] == b',' {
                    i += 1;
                    continue;
                }
                let (inner, end) = path_at(code, i);
                for p in inner {
                    let mut full = segs.clone();
                    full.extend(p);
                    out.push(full);
                }
                // `x as y`: the alias is no path.
                let mut j = skip_ws(end);
                if code[j..].starts_with("as ") {
                    j = skip_ws(j + 3);
                    while j < b.len() && word(b[j]) {
                        j += 1;
                    }
                }
                i = if j > i { j } else { i + 1 };
            }
        }
        let start = i;
        while i < b.len() && (word(b[i]) || b[i] == b'*') {
            i += 1;
        }
        if i == start {
            return (vec![segs], i);
        }
        segs.push(code[start..i].to_string());
        if code[i..].starts_with("::") && !code[i + 2..].starts_with('<') {
            i += 2;
        } else {
            return (vec![segs], i);
        }
    }
}

/// The module a path names, from module `here`: followed through the tree for as long as
/// its segments name modules.
fn resolve(tree: &Tree, here: &[String], path: &[String]) -> Vec<String> {
    let mut m: Vec<String> = here.to_vec();
    let mut segs = path.iter().peekable();
    match segs.peek().map(|s| s.as_str()) {
        Some("crate") => {
            m.truncate(1);
            segs.next();
        }
        Some("self") => {
            segs.next();
        }
        _ => {}
    }
    while segs.peek().map(|s| s.as_str()) == Some("super") {
        segs.next();
        if m.len() > 1 {
            m.pop();
        }
    }
    for s in segs {
        let is_child = tree.get(&m).is_some_and(|md| md.children.contains(s));
        if !is_child {
            break;
        }
        m.push(s.clone());
    }
    m
}

/// The files `file` (module path `module`) imports, by the rules at the top of this part.
fn imports_of(tree: &Tree, module: &[String], code: &str) -> Vec<String> {
    let b = code.as_bytes();
    let word = |c: u8| c.is_ascii_alphanumeric() || c == b'_';
    let own = &tree[module].file;
    let mut out = Vec::new();
    // The inline modules of this file, to know which module a position is in.
    let inline: Vec<(Vec<String>, usize, usize)> = tree
        .iter()
        .filter(|(p, md)| &md.file == own && p.len() > module.len() && p.starts_with(module))
        .filter_map(|(p, _)| {
            let name = p.last()?;
            let key = format!("mod {name}");
            let at = code.find(&key)?;
            let open = at + code[at..].find('{')?;
            let mut d = 0;
            for (k, &ch) in b.iter().enumerate().skip(open) {
                match ch {
                    b'{' => d += 1,
                    b'}' => {
                        d -= 1;
                        if d == 0 {
                            return Some((p.clone(), open, k));
                        }
                    }
                    _ => {}
                }
            }
            None
        })
        .collect();
    let mut i = 0;
    while i < b.len() {
        let starts_word = word(b[i]) && (i == 0 || !(word(b[i - 1]) || b[i - 1] == b'$'));
        let after_colons = i >= 2 && &code[i - 2..i] == "::";
        if !starts_word || after_colons {
            i += 1;
            continue;
        }
        let end = i + code[i..].bytes().take_while(|&c| word(c)).count();
        let first = &code[i..end];
        let here = inline
            .iter()
            .filter(|(_, a, z)| *a < i && i < *z)
            .max_by_key(|(p, _, _)| p.len())
            .map_or(module.to_vec(), |(p, _, _)| p.clone());
        let prefix = matches!(first, "crate" | "super" | "self");
        let child = tree[&here].children.iter().any(|c| c == first);
        if !(prefix || child) || !code[end..].starts_with("::") {
            i = end;
            continue;
        }
        let (paths, stop) = path_at(code, i);
        for p in paths {
            let target = resolve(tree, &here, &p);
            let file = &tree[&target].file;
            if file != own && !out.contains(file) {
                out.push(file.clone());
            }
        }
        i = stop.max(end);
    }
    out
}

/// File -> the files it imports, for every file of the library and of the binary.
fn import_graph(src: &Path) -> BTreeMap<String, Vec<String>> {
    let mut tree = Tree::new();
    let mut codes = BTreeMap::new();
    build_tree(src, "lib.rs", "lib", &mut tree, &mut codes);
    if src.join("main.rs").exists() {
        build_tree(src, "main.rs", "bin", &mut tree, &mut codes);
    }
    let mut graph = BTreeMap::new();
    for (path, md) in &tree {
        let own = tree.iter().find(|(_, m)| m.file == md.file).map(|(p, _)| p);
        if own != Some(path) {
            continue; // an inline module: its file is scanned as its parent
        }
        graph.insert(md.file.clone(), imports_of(&tree, path, &codes[&md.file]));
    }
    graph
}

/// The circles of a graph: its strongly connected parts of two files or more (Tarjan),
/// each with one loop through its first file, `a -> b -> a`.
fn cycles(graph: &BTreeMap<String, Vec<String>>) -> Vec<(Vec<String>, Vec<String>)> {
    struct T<'g> {
        g: &'g BTreeMap<String, Vec<String>>,
        index: BTreeMap<&'g str, usize>,
        low: BTreeMap<&'g str, usize>,
        stack: Vec<&'g str>,
        on: std::collections::BTreeSet<&'g str>,
        out: Vec<Vec<String>>,
    }
    fn visit<'g>(t: &mut T<'g>, v: &'g str) {
        let n = t.index.len();
        t.index.insert(v, n);
        t.low.insert(v, n);
        t.stack.push(v);
        t.on.insert(v);
        for w in t.g.get(v).into_iter().flatten() {
            let w = w.as_str();
            if !t.index.contains_key(w) {
                visit(t, w);
                let lw = t.low[w];
                let lv = t.low.get_mut(v).unwrap();
                *lv = (*lv).min(lw);
            } else if t.on.contains(w) {
                let iw = t.index[w];
                let lv = t.low.get_mut(v).unwrap();
                *lv = (*lv).min(iw);
            }
        }
        if t.low[v] == t.index[v] {
            let mut part = Vec::new();
            while let Some(w) = t.stack.pop() {
                t.on.remove(w);
                part.push(w.to_string());
                if w == v {
                    break;
                }
            }
            if part.len() > 1 {
                part.sort();
                t.out.push(part);
            }
        }
    }
    let mut t = T {
        g: graph,
        index: BTreeMap::new(),
        low: BTreeMap::new(),
        stack: Vec::new(),
        on: Default::default(),
        out: Vec::new(),
    };
    for v in graph.keys() {
        if !t.index.contains_key(v.as_str()) {
            visit(&mut t, v);
        }
    }
    let mut parts = t.out;
    parts.sort();
    parts
        .into_iter()
        .map(|part| {
            let lp = shortest_loop(graph, &part);
            (part, lp)
        })
        .collect()
}

/// The shortest loop from the first file of a strongly connected `part` back to it
/// (breadth first), `a -> b -> a`.
fn shortest_loop(graph: &BTreeMap<String, Vec<String>>, part: &[String]) -> Vec<String> {
    let start = &part[0];
    let mut prev: BTreeMap<&str, &str> = BTreeMap::new();
    let mut queue = std::collections::VecDeque::from([start.as_str()]);
    let mut last = None;
    'bfs: while let Some(v) = queue.pop_front() {
        for w in &graph[v] {
            if !part.contains(w) {
                continue;
            }
            if w == start {
                last = Some(v);
                break 'bfs;
            }
            if !prev.contains_key(w.as_str()) {
                prev.insert(w, v);
                queue.push_back(w);
            }
        }
    }
    let mut lp = vec![start.clone()];
    let mut v = last.expect("a strongly connected part has a loop");
    while v != start {
        lp.push(v.to_string());
        v = prev[v];
    }
    lp.push(start.clone());
    lp.reverse();
    lp
}

#[test]
fn no_two_files_import_each_other() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let graph = import_graph(&src);
    let mut files = Vec::new();
    rust_files(&src, &mut files);
    for f in &files {
        let rel = f.strip_prefix(&src).unwrap().display().to_string();
        assert!(graph.contains_key(&rel), "src/{rel} is in no module tree");
    }
    let problems: Vec<String> = cycles(&graph)
        .iter()
        .map(|(part, lp)| {
            format!(
                "import circle: {}\n    (files in it: {})",
                lp.join(" -> "),
                part.join(", ")
            )
        })
        .collect();
    assert!(problems.is_empty(), "{}", problems.join("\n"));
}

/// The graph's reader on small cases (so that a pass means something).
#[test]
fn the_import_graph_follows_paths_to_their_files() {
    let code = stripped(
        "//! [`crate::b`]\nuse crate::{a::X, b::{self, Y}};\nuse super::*;\n\
         fn f() { let s = \"crate::c::Z\"; let c = '{'; x::g(); }\n\
         pub(in crate::c) fn h() {}\n#[cfg(test)]\nmod tests { use super::z::W; }\n",
    );
    assert!(!code.contains("crate::b`") && !code.contains("crate::c::Z"));
    assert!(!code.contains("crate::c)"), "{code}");
    let mut tree = Tree::new();
    let root = vec!["lib".to_string()];
    let module = |file: &str, children: &[&str]| Module {
        file: file.into(),
        children: children.iter().map(|c| c.to_string()).collect(),
    };
    tree.insert(root.clone(), module("lib.rs", &["a", "b", "c", "m"]));
    let at = |p: &[&str]| {
        std::iter::once("lib")
            .chain(p.iter().copied())
            .map(String::from)
            .collect::<Vec<_>>()
    };
    tree.insert(at(&["a"]), module("a.rs", &[]));
    tree.insert(at(&["b"]), module("b/mod.rs", &[]));
    tree.insert(at(&["c"]), module("c.rs", &[]));
    tree.insert(at(&["m"]), module("m/mod.rs", &["x", "z", "tests"]));
    tree.insert(at(&["m", "x"]), module("m/x.rs", &[]));
    tree.insert(at(&["m", "z"]), module("m/z.rs", &[]));
    tree.insert(at(&["m", "tests"]), module("m/mod.rs", &[]));
    let mut got = imports_of(&tree, &at(&["m"]), &code);
    got.sort();
    // `super::*` from `m` is the crate root; `super::z` inside `mod tests` is `m/z.rs`.
    assert_eq!(got, ["a.rs", "b/mod.rs", "lib.rs", "m/x.rs", "m/z.rs"]);
    let g: BTreeMap<String, Vec<String>> = [
        ("a", vec!["b"]),
        ("b", vec!["c"]),
        ("c", vec!["a"]),
        ("d", vec!["a"]),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_string(), v.into_iter().map(String::from).collect()))
    .collect();
    assert_eq!(
        cycles(&g),
        [(
            vec!["a".to_string(), "b".into(), "c".into()],
            vec!["a".to_string(), "b".into(), "c".into(), "a".into()]
        )]
    );
}
