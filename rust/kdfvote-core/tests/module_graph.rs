//! The crate's modules use each other one way, in the layers of docs/DESIGN's Layout (as
//! `tests/test_imports.py` checks for the Python package).
//!
//! Every `crate::` path in `src/**/*.rs` (in `use` items or in code, tests included; comments
//! left out) is an edge from the module of its file to the longest module its path names, and
//! so is a file-level `use super::` in a module file below `src/`. Items of the crate root
//! (`Point`) belong to no module and make no edge; `lib.rs` only declares the modules and
//! re-exports the entry points. The graph must have no cycle, every module must be in
//! [`ORDER`], each may use only modules listed before it, and the renderer may use nothing
//! outside `render/` but `alloc`.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// The modules bottom up: each may use only the ones before it. One line per layer.
const ORDER: &[&[&str]] = &[
    // leaves
    &["alloc", "error", "rng", "circle", "input"],
    // the f32 inlier-count SIMD kernel over a checked, padded voter layout
    &["kernel"],
    // voters and their layout; circle-pair hypotheses
    &["voters", "hypotheses"],
    // counts per hypothesis, exact f64 tie-breaks, the winner's rule
    &["score", "ties", "winner"],
    // the preemptive schedule; Gauss-Newton refinement
    &["preemptive", "refine"],
    // fork-safe pools; the two votes' entry points
    &["parallel", "vote", "direction"],
    // the renderer, a tree of its own
    &[
        "render::error",
        "render::scene",
        "render::geometry",
        "render::check",
        "render::raster",
        "render",
        "render::tests",
    ],
];

/// What the renderer may use outside `render/`.
const RENDER_USES: &[&str] = &["alloc"];

type Graph = BTreeMap<String, BTreeSet<String>>;

/// The module a file under `src/` defines (`None` for the crate root).
fn module_of(rel: &Path) -> Option<String> {
    let mut parts: Vec<String> = rel
        .iter()
        .map(|p| p.to_string_lossy().into_owned())
        .collect();
    let file = parts.pop()?;
    let stem = file.strip_suffix(".rs")?;
    if parts.is_empty() && (stem == "lib" || stem == "main") {
        return None;
    }
    if stem != "mod" {
        parts.push(stem.to_string());
    }
    Some(parts.join("::"))
}

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for entry in std::fs::read_dir(dir).expect("readable src/") {
        let path = entry.expect("a directory entry").path();
        if path.is_dir() {
            rust_files(&path, out);
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
}

/// `src` without its comments (line and block), string literals kept.
fn strip_comments(src: &str) -> String {
    let b = src.as_bytes();
    let (mut out, mut i) = (Vec::with_capacity(b.len()), 0);
    while i < b.len() {
        if b[i] == b'"' {
            // a string: copy up to its closing quote, skipping escaped characters
            out.push(b[i]);
            i += 1;
            while i < b.len() && b[i] != b'"' {
                let step = if b[i] == b'\\' { 2 } else { 1 };
                out.extend_from_slice(&b[i..(i + step).min(b.len())]);
                i += step;
            }
            if i < b.len() {
                out.push(b[i]);
                i += 1;
            }
        } else if b[i] == b'\'' && i + 2 < b.len() && b[i + 2] == b'\'' {
            // a one-byte char literal such as '"'
            out.extend_from_slice(&b[i..i + 3]);
            i += 3;
        } else if b[i..].starts_with(b"//") {
            while i < b.len() && b[i] != b'\n' {
                i += 1;
            }
        } else if b[i..].starts_with(b"/*") {
            let mut depth = 0;
            while i < b.len() {
                if b[i..].starts_with(b"/*") {
                    depth += 1;
                    i += 2;
                } else if b[i..].starts_with(b"*/") {
                    depth -= 1;
                    i += 2;
                    if depth == 0 {
                        break;
                    }
                } else {
                    if b[i] == b'\n' {
                        out.push(b'\n'); // keep line starts where they were
                    }
                    i += 1;
                }
            }
        } else {
            out.push(b[i]);
            i += 1;
        }
    }
    String::from_utf8(out).expect("UTF-8 in, UTF-8 out")
}

fn is_ident(c: u8) -> bool {
    c.is_ascii_alphanumeric() || c == b'_'
}

/// The paths of a use tree or path at the start of `s` (after `crate::`), each prefixed by
/// `prefix`: `a::b`, `a::{b, c::d}`, `{a, b::*}`.
fn paths(s: &[u8], prefix: &[String], out: &mut Vec<Vec<String>>) -> usize {
    let mut segs = prefix.to_vec();
    let mut i = 0;
    loop {
        while i < s.len() && s[i].is_ascii_whitespace() {
            i += 1;
        }
        if i < s.len() && s[i] == b'{' {
            i += 1;
            loop {
                while i < s.len() && (s[i].is_ascii_whitespace() || s[i] == b',') {
                    i += 1;
                }
                if i >= s.len() || s[i] == b'}' {
                    return i + 1;
                }
                i += paths(&s[i..], &segs, out);
            }
        }
        let start = i;
        while i < s.len() && is_ident(s[i]) {
            i += 1;
        }
        if i > start {
            segs.push(String::from_utf8_lossy(&s[start..i]).into_owned());
        }
        if s[i..].starts_with(b"::") {
            i += 2;
            continue;
        }
        if segs.len() > prefix.len() {
            out.push(segs);
        }
        return i;
    }
}

/// The modules (of `modules`) that the source of module `this` names through `crate::` paths
/// and file-level `use super::` items.
fn references(src: &str, this: &str, modules: &BTreeSet<String>) -> BTreeSet<String> {
    let code = strip_comments(src);
    let b = code.as_bytes();
    let mut found: Vec<Vec<String>> = Vec::new();
    for (at, _) in code.match_indices("crate::") {
        if at > 0 && (is_ident(b[at - 1]) || b[at - 1] == b'$') {
            continue; // `other_crate::` or `$crate::`
        }
        paths(&b[at + "crate::".len()..], &[], &mut found);
    }
    let parent: Vec<String> = match this.rsplit_once("::") {
        Some((p, _)) => p.split("::").map(String::from).collect(),
        None => Vec::new(),
    };
    for line in code.lines() {
        // Only a file-level item: inside an inline `mod` (indented) `super` is this module.
        if let Some(rest) = line
            .strip_prefix("use super::")
            .or_else(|| line.strip_prefix("pub(crate) use super::"))
        {
            paths(rest.as_bytes(), &parent, &mut found);
        }
    }
    let mut out = BTreeSet::new();
    for path in found {
        // the longest prefix of the path that is a module
        let target = (1..=path.len())
            .rev()
            .map(|n| path[..n].join("::"))
            .find(|m| modules.contains(m));
        if let Some(t) = target {
            if t != this {
                out.insert(t);
            }
        }
    }
    out
}

/// The module graph of the sources `(module, text)`.
fn graph(sources: &[(String, String)]) -> Graph {
    let modules: BTreeSet<String> = sources.iter().map(|(m, _)| m.clone()).collect();
    sources
        .iter()
        .map(|(m, src)| (m.clone(), references(src, m, &modules)))
        .collect()
}

/// A cycle of `g` (its modules in order, the first repeated at the end), if it has one.
fn find_cycle(g: &Graph) -> Option<Vec<String>> {
    fn visit<'a>(
        g: &'a Graph,
        m: &'a str,
        state: &mut BTreeMap<&'a str, bool>, // false: on the path, true: done
        path: &mut Vec<&'a str>,
    ) -> Option<Vec<String>> {
        match state.get(m) {
            Some(true) => return None,
            Some(false) => {
                let from = path.iter().position(|&p| p == m).expect("on the path");
                let mut cycle: Vec<String> = path[from..].iter().map(|s| s.to_string()).collect();
                cycle.push(m.to_string());
                return Some(cycle);
            }
            None => {}
        }
        state.insert(m, false);
        path.push(m);
        for next in g.get(m).into_iter().flatten() {
            if let Some(c) = visit(g, next, state, path) {
                return Some(c);
            }
        }
        path.pop();
        state.insert(m, true);
        None
    }
    let mut state = BTreeMap::new();
    for m in g.keys() {
        if let Some(c) = visit(g, m, &mut state, &mut Vec::new()) {
            return Some(c);
        }
    }
    None
}

/// The edges of `g` that break `order` (a module using one not listed before it), and the
/// modules missing from it or listed but absent.
fn layer_violations(g: &Graph, order: &[&str]) -> Vec<String> {
    let rank: BTreeMap<&str, usize> = order.iter().enumerate().map(|(i, &m)| (m, i)).collect();
    let mut bad = Vec::new();
    for (m, uses) in g {
        let Some(&r) = rank.get(m.as_str()) else {
            bad.push(format!("{m} is not in the declared order"));
            continue;
        };
        for u in uses {
            if rank.get(u.as_str()).is_none_or(|&ru| ru >= r) {
                bad.push(format!("{m} uses {u}, which is not below it"));
            }
        }
    }
    for m in order {
        if !g.contains_key(*m) {
            bad.push(format!("{m} is declared but has no file"));
        }
    }
    bad
}

fn crate_sources() -> Vec<(String, String)> {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = Vec::new();
    rust_files(&src, &mut files);
    files.sort();
    files
        .iter()
        .filter_map(|f| {
            let m = module_of(f.strip_prefix(&src).expect("under src/"))?;
            Some((m, std::fs::read_to_string(f).expect("readable source")))
        })
        .collect()
}

fn sources(list: &[(&str, &str)]) -> Vec<(String, String)> {
    list.iter()
        .map(|(m, s)| (m.to_string(), s.to_string()))
        .collect()
}

#[test]
fn the_crate_has_no_module_cycle() {
    let g = graph(&crate_sources());
    assert!(g.len() > 20, "read {} modules", g.len());
    assert!(g["vote"].contains("winner") && g["render"].contains("render::raster"));
    if let Some(cycle) = find_cycle(&g) {
        panic!("module cycle: {}", cycle.join(" -> "));
    }
}

#[test]
fn the_crate_follows_the_declared_layers() {
    let g = graph(&crate_sources());
    let order: Vec<&str> = ORDER.iter().flat_map(|l| l.iter().copied()).collect();
    let bad = layer_violations(&g, &order);
    assert!(bad.is_empty(), "{}", bad.join("\n"));
}

#[test]
fn the_renderer_uses_only_its_own_tree_and_alloc() {
    let g = graph(&crate_sources());
    for (m, uses) in g.iter().filter(|(m, _)| m.starts_with("render")) {
        for u in uses {
            let inside = u == "render" || u.starts_with("render::");
            assert!(inside || RENDER_USES.contains(&u.as_str()), "{m} uses {u}");
        }
    }
}

#[test]
fn module_names_come_from_file_paths() {
    let m = |p: &str| module_of(Path::new(p));
    assert_eq!(m("lib.rs"), None);
    assert_eq!(m("kernel.rs").as_deref(), Some("kernel"));
    assert_eq!(m("render/mod.rs").as_deref(), Some("render"));
    assert_eq!(m("render/check.rs").as_deref(), Some("render::check"));
}

#[test]
fn references_are_crate_paths_outside_comments() {
    let modules: BTreeSet<String> = ["a", "b", "c", "d", "e", "f", "r", "r::x", "r::y"]
        .iter()
        .map(|s| s.to_string())
        .collect();
    let src = r#"
use crate::{a::Thing, b, r::x::{self, More}};
use crate::Point; // a root item: no edge
// use crate::d::Commented;
/* crate::d::Blocked /* nested */ crate::d */
fn f() -> u32 {
    let s = "a \" quote"; // crate::d
    let q = '"'; // a char, not the start of a string
    crate::c::call() + other_crate::e::call() + crate::f::g::h()
}
"#;
    let got = references(src, "z", &modules);
    let want: BTreeSet<String> = ["a", "b", "c", "f", "r::x"]
        .iter()
        .map(|s| s.to_string())
        .collect();
    assert_eq!(got, want);
    // A file-level `use super::` from r::y names its sibling; an indented one (an inline
    // test module) names the file's own module and makes no edge.
    let src = "use super::x::Item;\nmod tests {\n    use super::*;\n}\n";
    assert_eq!(
        references(src, "r::y", &modules),
        BTreeSet::from(["r::x".to_string()])
    );
    // Its own paths are no edge.
    assert!(references("use crate::a::b;", "a", &modules).is_empty());
}

#[test]
fn the_checker_finds_a_cycle() {
    let cyclic = graph(&sources(&[
        ("low", "pub fn f() {}"),
        ("mid", "use crate::low::f;\nuse crate::top::g;"),
        ("top", "fn h() { crate::mid::k() }"),
    ]));
    let cycle = find_cycle(&cyclic).expect("mid -> top -> mid");
    assert_eq!(cycle.first(), cycle.last());
    assert!(cycle.contains(&"mid".to_string()) && cycle.contains(&"top".to_string()));
    assert!(!cycle.contains(&"low".to_string()));
    assert!(!layer_violations(&cyclic, &["low", "mid", "top"]).is_empty());
    // A test module counts too: a cycle through test code is a cycle.
    let through_tests = graph(&sources(&[
        ("a", "#[cfg(test)]\nmod tests {\n    use crate::b::x;\n}"),
        ("b", "use crate::a::y;"),
    ]));
    assert!(find_cycle(&through_tests).is_some());
    let acyclic = graph(&sources(&[
        ("low", ""),
        ("mid", "use crate::low::f;"),
        ("top", "use crate::{low, mid::g};"),
    ]));
    assert_eq!(find_cycle(&acyclic), None);
    assert!(layer_violations(&acyclic, &["low", "mid", "top"]).is_empty());
    // Out of order, missing or stale entries are reported.
    assert_eq!(layer_violations(&acyclic, &["mid", "low", "top"]).len(), 1);
    assert_eq!(layer_violations(&acyclic, &["low", "mid"]).len(), 1);
    assert_eq!(
        layer_violations(&acyclic, &["low", "mid", "top", "gone"]).len(),
        1
    );
}
