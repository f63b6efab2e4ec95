//! The crate's layers import only the layers below them.
//!
//! Every top-level module has a rank; a module may use its own items and those of modules of
//! lower rank, never a sibling of its rank or a higher one. So the engine never reaches into
//! models, learners never into planners, and no generic layer into `env` (an application of
//! the library). A name re-exported at the crate root (`crate::SysAdmin`) counts as the module
//! it comes from, so the root's re-exports are no way around the rule. Test modules
//! (`#[cfg(test)] mod …`) are exempt: they are not part of the library and may compare against
//! a higher layer's reference implementation.
//!
//! The test reads the source tree: every `crate::…` path in code and every `super::` chain that
//! climbs to the crate root (comments and doc examples are user code and skipped), grouped
//! imports `crate::{a, b::c}` included. Not followed: aliases (`use crate::{self as c}`), which
//! this crate does not use.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The rank of every top-level module (lower ranks are more basic).
const RANKS: &[(&str, u32)] = &[
    ("error", 0),
    ("simd", 0),
    ("builder", 0),
    ("rng", 1),
    ("memory", 1),
    ("linalg", 1),
    ("factor", 2),
    ("graph", 3),
    ("elimination", 4),
    ("uai", 4),
    ("mdp", 5),
    ("eval", 6),
    ("basis", 6),
    ("qfunction", 7),
    ("learn", 8),
    ("planning", 8),
    ("env", 9),
    ("nalgebra", 9),
];

fn rank(module: &str) -> Option<u32> {
    RANKS.iter().find(|(m, _)| *m == module).map(|&(_, r)| r)
}

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.is_dir() {
            rust_files(&path, out);
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
}

/// The file's code lines (1-based line number, text) without comments and without test
/// modules: a `#[cfg(test)]` followed by `mod name {` skips that module, up to its matching
/// closing brace (counted over the code, outside comments; string literals in this crate's
/// test modules do not hold unbalanced braces).
fn code_lines(text: &str) -> Vec<(usize, String)> {
    let lines: Vec<&str> = text.lines().collect();
    let mut out = Vec::new();
    let mut i = 0;
    while i < lines.len() {
        let t = lines[i].trim_start();
        if t.starts_with("#[cfg(test)]") {
            let next = (i + 1..lines.len()).find(|&j| !lines[j].trim().is_empty());
            if let Some(j) = next
                && lines[j].trim_start().starts_with("mod ")
                && lines[j].contains('{')
            {
                // Skip to the line where the module's braces balance.
                let mut depth = 0i64;
                let mut k = j;
                while k < lines.len() {
                    depth += brace_balance(strip_comment(lines[k].trim_start()));
                    if depth <= 0 {
                        break;
                    }
                    k += 1;
                }
                i = k + 1;
                continue;
            }
        }
        if !t.starts_with("//") {
            out.push((i + 1, strip_comment(t).to_string()));
        }
        i += 1;
    }
    out
}

/// `{` minus `}` in a line of code, outside string and char literals (`"{"`, `'}'`, `'\''`).
fn brace_balance(code: &str) -> i64 {
    let b = code.as_bytes();
    let (mut depth, mut i) = (0i64, 0);
    while i < b.len() {
        match b[i] {
            b'"' => {
                i += 1;
                while i < b.len() && b[i] != b'"' {
                    i += if b[i] == b'\\' { 2 } else { 1 };
                }
            }
            // A char literal: 'x' or '\x' (a lifetime has no closing quote there).
            b'\'' if i + 2 < b.len() && b[i + 2] == b'\'' => i += 2,
            b'\'' if i + 3 < b.len() && b[i + 1] == b'\\' && b[i + 3] == b'\'' => i += 3,
            b'{' => depth += 1,
            b'}' => depth -= 1,
            _ => {}
        }
        i += 1;
    }
    depth
}

/// `t` without a trailing `//` comment (not inside a string: this crate has no "//" literals in
/// code lines that import).
fn strip_comment(t: &str) -> &str {
    match t.find("//") {
        Some(p) if !t[..p].contains('"') => &t[..p],
        _ => t,
    }
}

/// The first path segment of every item named in a grouped import's body `a, b::c, d::{e}`.
fn group_heads(body: &str) -> Vec<String> {
    let mut heads = Vec::new();
    let (mut depth, mut start) = (0, 0);
    let bytes = body.as_bytes();
    for (i, &c) in bytes.iter().enumerate() {
        match c {
            b'{' => depth += 1,
            b'}' => depth -= 1,
            b',' if depth == 0 => {
                heads.push(body[start..i].to_string());
                start = i + 1;
            }
            _ => {}
        }
    }
    heads.push(body[start..].to_string());
    heads
        .iter()
        .map(|h| {
            h.trim()
                .split("::")
                .next()
                .unwrap()
                .split_whitespace()
                .next()
                .unwrap_or("")
                .to_string()
        })
        .filter(|h| !h.is_empty())
        .collect()
}

/// Every name the crate root re-exports (`pub use module::…`), with its module.
fn root_reexports(lib: &str) -> BTreeMap<String, String> {
    let mut out = BTreeMap::new();
    let code: String = code_lines(lib)
        .into_iter()
        .map(|(_, l)| l)
        .collect::<Vec<_>>()
        .join(" ");
    for stmt in code.split(';') {
        let Some(rest) = stmt.trim().strip_prefix("pub use ") else {
            continue;
        };
        let module = rest.split("::").next().unwrap().trim().to_string();
        if rank(&module).is_none() {
            continue; // an external crate (rand)
        }
        let names: Vec<String> = match rest.find('{') {
            Some(p) => rest[p + 1..rest.rfind('}').unwrap()]
                .split(',')
                .map(|n| n.trim().rsplit("::").next().unwrap().to_string())
                .filter(|n| !n.is_empty())
                .collect(),
            None => vec![rest.rsplit("::").next().unwrap().trim().to_string()],
        };
        for n in names {
            out.insert(n, module.clone());
        }
    }
    out
}

/// The module path of a source file (`src/a/b.rs` and `src/a/b/mod.rs` are `["a", "b"]`).
fn module_path(rel: &Path) -> Vec<String> {
    let mut parts: Vec<String> = rel
        .components()
        .map(|c| c.as_os_str().to_string_lossy().into_owned())
        .collect();
    let last = parts.pop().unwrap_or_default();
    let stem = last.trim_end_matches(".rs");
    if stem != "mod" && stem != "lib" {
        parts.push(stem.to_string());
    }
    parts
}

/// The modules a file's code names through `crate::` or a chain of `super::` that reaches the
/// crate root (directly or through a root re-export), with the line of each use. `path` is the
/// file's module path ([`module_path`]).
fn imports(text: &str, path: &[String], root: &BTreeMap<String, String>) -> Vec<(usize, String)> {
    let lines = code_lines(text);
    let joined: String = lines
        .iter()
        .map(|(_, l)| l.as_str())
        .collect::<Vec<_>>()
        .join("\n");
    let line_of = |offset: usize| lines[joined[..offset].matches('\n').count()].0;
    let resolve = |name: &str| -> Option<String> {
        if rank(name).is_some() {
            Some(name.to_string())
        } else {
            root.get(name).cloned()
        }
    };
    let bytes = joined.as_bytes();
    let is_ident = |b: u8| b.is_ascii_alphanumeric() || b == b'_';
    let mut out = Vec::new();
    let mut at = 0;
    while at < joined.len() {
        // A path start: `crate::` or `super::` not preceded by an identifier character.
        let rest = &bytes[at..];
        let (is_crate, is_super) = (rest.starts_with(b"crate"), rest.starts_with(b"super"));
        if !(is_crate || is_super) || (at > 0 && is_ident(bytes[at - 1])) {
            at += 1;
            continue;
        }
        let start = at;
        let mut pos = at + 5;
        let skip_ws = |mut p: usize| {
            while p < bytes.len() && bytes[p].is_ascii_whitespace() {
                p += 1;
            }
            p
        };
        // The path's prefix: `crate` or `super` (repeated), each followed by `::`.
        let mut supers = usize::from(is_super);
        let mut ok = joined[skip_ws(pos)..].starts_with("::");
        if ok {
            pos = skip_ws(pos) + 2;
        }
        while ok && is_super && joined[skip_ws(pos)..].starts_with("super") {
            let q = skip_ws(pos) + 5;
            if q < bytes.len() && is_ident(bytes[q]) {
                break;
            }
            if !joined[skip_ws(q)..].starts_with("::") {
                ok = false;
                break;
            }
            supers += 1;
            pos = skip_ws(q) + 2;
        }
        at = pos.max(start + 1);
        if !ok {
            continue;
        }
        // Where the prefix points: the crate root, or a module inside `path[0]` (the file's
        // own top-level module, which the rule allows).
        if is_super && supers < path.len() {
            continue;
        }
        if is_super && supers > path.len() {
            continue; // above the crate root: not valid Rust, nothing to check
        }
        let p = skip_ws(pos);
        let body = &joined[p..];
        if let Some(group) = body.strip_prefix('{') {
            let mut depth = 1;
            let end = group
                .char_indices()
                .find(|&(_, c)| {
                    if c == '{' {
                        depth += 1;
                    } else if c == '}' {
                        depth -= 1;
                    }
                    depth == 0
                })
                .map(|(i, _)| i)
                .expect("unclosed crate::{ group");
            for h in group_heads(&group[..end]) {
                if let Some(m) = resolve(&h) {
                    out.push((line_of(start), m));
                }
            }
        } else {
            let name: String = body
                .chars()
                .take_while(|c| c.is_ascii_alphanumeric() || *c == '_')
                .collect();
            if let Some(m) = resolve(&name) {
                out.push((line_of(start), m));
            }
        }
    }
    out
}

#[test]
fn every_layer_imports_only_lower_layers() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = Vec::new();
    rust_files(&src, &mut files);
    assert!(files.len() > 20, "source tree not found at {src:?}");
    let lib = std::fs::read_to_string(src.join("lib.rs")).unwrap();
    let root = root_reexports(&lib);
    // The parser sees the root's re-exports, the environments' among them.
    assert_eq!(root.get("SysAdmin").map(String::as_str), Some("env"));
    assert_eq!(
        root.get("EliminationPlan").map(String::as_str),
        Some("elimination")
    );
    assert_eq!(root.get("Error").map(String::as_str), Some("error"));
    let mut offenders = Vec::new();
    let mut modules_seen = std::collections::BTreeSet::new();
    for f in &files {
        let rel = f.strip_prefix(&src).unwrap();
        if rel == Path::new("lib.rs") {
            continue;
        }
        let module = rel
            .components()
            .next()
            .unwrap()
            .as_os_str()
            .to_string_lossy()
            .trim_end_matches(".rs")
            .to_string();
        let Some(own) = rank(&module) else {
            offenders.push(format!("{}: module `{module}` has no rank", rel.display()));
            continue;
        };
        modules_seen.insert(module.clone());
        let text = std::fs::read_to_string(f).unwrap();
        // `super::` chains are resolved from the file's path, which is exact only without
        // inline modules: refuse any but test modules (which `code_lines` skips).
        for (line, code) in code_lines(&text) {
            let t = code
                .trim_start()
                .trim_start_matches("pub ")
                .trim_start_matches("pub(crate) ");
            if t.starts_with("mod ") && t.contains('{') {
                offenders.push(format!(
                    "{}:{line}: an inline module (the layering test resolves super:: by file)",
                    rel.display()
                ));
            }
        }
        for (line, used) in imports(&text, &module_path(rel), &root) {
            let r = rank(&used).unwrap();
            if used != module && r >= own {
                offenders.push(format!(
                    "{}:{line}: `{module}` (rank {own}) uses `{used}` (rank {r})",
                    rel.display()
                ));
            }
        }
    }
    // Every ranked module exists (a renamed module must be re-ranked, not silently skipped).
    for (m, _) in RANKS {
        assert!(
            modules_seen.contains(*m),
            "no source for ranked module `{m}`"
        );
    }
    assert!(
        offenders.is_empty(),
        "layering violations:\n{}",
        offenders.join("\n")
    );
}

/// The parser finds what the rule needs: direct paths, grouped and nested imports, root
/// re-exports, macro paths; and skips comments, doc examples and test modules.
#[test]
fn the_parser_finds_every_kind_of_import() {
    let lib = "pub mod env;\npub use env::sysadmin::{SysAdmin, Topology};\n\
               pub use graph::CoordinationGraph;\npub use rand;\n";
    let root = root_reexports(lib);
    assert_eq!(root.get("SysAdmin").map(String::as_str), Some("env"));
    assert_eq!(root.get("Topology").map(String::as_str), Some("env"));
    assert_eq!(
        root.get("CoordinationGraph").map(String::as_str),
        Some("graph")
    );
    assert!(!root.contains_key("rand"));
    let text = "use crate::error::Result;\n\
                use crate::{\n    SysAdmin,\n    learn::{lspi, qlearning},\n};\n\
                // use crate::planning::FactoredLp;\n\
                /// [`crate::env`] in a doc comment\n\
                fn f() { $crate::simd::avx2(); let x = other_crate::y; }\n\
                #[cfg(test)]\nmod tests {\n    use crate::eval::evaluate;\n}\n\
                use super::super::planning::FactoredLp;\n\
                use super::plan::Step;\n\
                let y = crate::\n    uai::read;\n";
    let path = ["elimination".to_string(), "batch".to_string()];
    let found: Vec<(usize, String)> = imports(text, &path, &root);
    let modules: Vec<&str> = found.iter().map(|(_, m)| m.as_str()).collect();
    // `super::plan` stays inside `elimination`; `super::super::planning` reaches the root.
    assert_eq!(
        modules,
        ["error", "env", "learn", "simd", "planning", "uai"]
    );
    let lines: Vec<usize> = found.iter().map(|&(l, _)| l).collect();
    assert_eq!(lines, [1, 2, 2, 8, 13, 15]);
    // In a top-level file `super::` is the crate root.
    let top = imports("use super::env::SysAdmin;\n", &["graph".to_string()], &root);
    assert_eq!(top, [(1, "env".to_string())]);
    // Code after a test module is still read.
    let after = imports(
        "#[cfg(test)]\nmod helpers {}\nuse crate::env::SysAdmin;\n",
        &["factor".to_string()],
        &root,
    );
    assert_eq!(after, [(3, "env".to_string())]);
    // Braces inside literals of a test module do not end or extend its skip.
    let literals = imports(
        "#[cfg(test)]\nmod tests {\n    const C: char = '{';\n    let s = \"}}\";\n}\nuse crate::env::X;\n",
        &["factor".to_string()],
        &root,
    );
    assert_eq!(literals, [(6, "env".to_string())]);
    assert_eq!(brace_balance("f('{', \"}\", '\\'', x) {"), 1);
    assert_eq!(
        module_path(Path::new("elimination/mod.rs")),
        ["elimination"]
    );
    assert_eq!(
        module_path(Path::new("learn/lspi/dense.rs")),
        ["learn", "lspi", "dense"]
    );
}
