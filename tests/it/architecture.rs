//! The architecture the docs promise, checked on the source: the engine's
//! manifest and code free of runtime, logging and I/O; no import cycle between
//! the files of a crate; no source file over [`MAX_LINES`] lines without a
//! reason in its header.
//!
//! The import graph is read from the text: every `crate::`, `super::` and
//! `self::` path (in `use` items, braces expanded, and inline) is resolved to
//! the deepest file-module it names. A module's own submodules are part of it
//! (a parent that declares and re-exports its children is no cycle); unit-test
//! modules (`#[cfg(test)]` onwards) and comments are left out.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// Longest a source file may be (lines before its unit tests) unless its
/// header says why (a line `//! Long because …`).
const MAX_LINES: usize = 700;

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("tests/ is in the repository")
        .to_path_buf()
}

type Module = Vec<String>;

/// Every `.rs` file below `dir`.
fn rust_files(dir: &Path) -> Vec<PathBuf> {
    fn walk(dir: &Path, out: &mut Vec<PathBuf>) {
        for e in std::fs::read_dir(dir).expect("a source folder") {
            let p = e.expect("a folder entry").path();
            if p.is_dir() {
                walk(&p, out);
            } else if p.extension().is_some_and(|x| x == "rs") {
                out.push(p);
            }
        }
    }
    let mut files = Vec::new();
    walk(dir, &mut files);
    files
}

/// Every `.rs` file below `src`, by module path (`a/b.rs` and `a/b/mod.rs`
/// are `[a, b]`; `lib.rs`/`main.rs` are `[]`).
fn modules(src: &Path) -> BTreeMap<Module, PathBuf> {
    rust_files(src)
        .into_iter()
        .filter_map(|p| {
            let rel = p.strip_prefix(src).ok()?.with_extension("");
            let mut parts: Module = rel
                .components()
                .map(|c| c.as_os_str().to_string_lossy().into_owned())
                .collect();
            if matches!(
                parts.last().map(String::as_str),
                Some("mod" | "lib" | "main")
            ) {
                parts.pop();
            }
            // A binary's main.rs and the library's lib.rs are both the root;
            // keep the library's.
            (!(p.ends_with("main.rs") && src.join("lib.rs").exists())).then_some((parts, p))
        })
        .collect()
}

/// The code of a file without its unit tests and comments.
fn code(text: &str) -> String {
    let body = text.split("#[cfg(test)]").next().unwrap_or("");
    body.lines()
        .map(|l| l.find("//").map_or(l, |i| &l[..i]))
        .collect::<Vec<_>>()
        .join("\n")
}

/// `a::{b, c::{d, e}}` → `a::b`, `a::c::d`, `a::c::e`.
fn expand(tree: &str) -> Vec<String> {
    let tree = tree.trim();
    let Some(open) = tree.find('{') else {
        return vec![tree.to_string()];
    };
    let close = tree.rfind('}').filter(|&c| c > open).unwrap_or(tree.len());
    let (prefix, body) = (&tree[..open], &tree[open + 1..close]);
    let (mut parts, mut depth, mut cur) = (Vec::new(), 0, String::new());
    for ch in body.chars() {
        match ch {
            '{' => depth += 1,
            '}' => depth -= 1,
            _ => {}
        }
        if ch == ',' && depth == 0 {
            parts.push(std::mem::take(&mut cur));
        } else {
            cur.push(ch);
        }
    }
    parts.push(cur);
    parts
        .iter()
        .filter(|p| !p.trim().is_empty())
        .flat_map(|p| expand(&format!("{prefix}{}", p.trim())))
        .collect()
}

/// The relative paths (`crate::…`, `super::…`, `self::…`) a file's code uses.
fn paths(code: &str) -> Vec<Vec<String>> {
    let mut out = Vec::new();
    let mut split = |path: &str| {
        let path = path.split(" as ").next().unwrap_or(path).trim();
        let segs: Vec<String> = path
            .split("::")
            .map(|s| s.trim().to_string())
            .filter(|s| !s.is_empty() && s != "*")
            .collect();
        if segs
            .first()
            .is_some_and(|s| ["crate", "super", "self"].contains(&s.as_str()))
        {
            out.push(segs);
        }
    };
    let mut rest = code;
    while let Some(i) = rest.find("use ") {
        // A `use` item starts its line (after `pub`, `pub(crate)` …), which
        // leaves out the word inside strings ("… use a USB 3 port").
        let line_start = rest[..i].rfind('\n').map_or(0, |n| n + 1);
        let before = rest[line_start..i].trim();
        let boundary = before.is_empty() || before.starts_with("pub") || before.ends_with(']');
        let after = &rest[i + 4..];
        match after.find(';') {
            Some(end) if boundary => {
                for p in expand(&after[..end]) {
                    split(&p);
                }
                rest = &after[end..];
            }
            _ => rest = after,
        }
    }
    // Inline paths: `crate::a::b(…)`, `super::x::Y`.
    for head in ["crate::", "super::", "self::"] {
        let mut rest = code;
        while let Some(i) = rest.find(head) {
            let boundary = i == 0
                || !rest.as_bytes()[i - 1].is_ascii_alphanumeric()
                    && rest.as_bytes()[i - 1] != b'_'
                    && rest.as_bytes()[i - 1] != b':';
            let tail = &rest[i..];
            let end = tail
                .find(|c: char| !(c.is_alphanumeric() || c == '_' || c == ':'))
                .unwrap_or(tail.len());
            if boundary {
                split(&tail[..end]);
            }
            rest = &tail[end.max(1)..];
        }
    }
    out
}

/// File-to-file import edges of the crate whose source is `src`.
fn graph(src: &Path) -> BTreeMap<Module, BTreeSet<Module>> {
    let mods = modules(src);
    let mut edges = BTreeMap::new();
    for (m, file) in &mods {
        let text = std::fs::read_to_string(file).expect("a readable source file");
        let mut to = BTreeSet::new();
        for segs in paths(&code(&text)) {
            let (mut base, mut rest): (Module, &[String]) = match segs[0].as_str() {
                "crate" => (Vec::new(), &segs[1..]),
                "self" => (m.clone(), &segs[1..]),
                _ => (m[..m.len().saturating_sub(1)].to_vec(), &segs[1..]),
            };
            while rest.first().is_some_and(|s| s == "super") {
                base.pop();
                rest = &rest[1..];
            }
            base.extend(rest.iter().cloned());
            let target = (0..=base.len())
                .rev()
                .map(|k| base[..k].to_vec())
                .find(|p| mods.contains_key(p));
            if let Some(t) = target {
                // A module's own submodules are part of it.
                if !t.starts_with(m) {
                    to.insert(t);
                }
            }
        }
        edges.insert(m.clone(), to);
    }
    edges
}

/// The cycles (strongly connected sets of more than one file) of `edges`.
fn cycles(edges: &BTreeMap<Module, BTreeSet<Module>>) -> Vec<Vec<Module>> {
    // Kosaraju: order by finish time, then collect on the reversed graph.
    fn visit(
        v: &Module,
        edges: &BTreeMap<Module, BTreeSet<Module>>,
        seen: &mut BTreeSet<Module>,
        order: &mut Vec<Module>,
    ) {
        if !seen.insert(v.clone()) {
            return;
        }
        for w in edges.get(v).into_iter().flatten() {
            visit(w, edges, seen, order);
        }
        order.push(v.clone());
    }
    let mut seen = BTreeSet::new();
    let mut order = Vec::new();
    for v in edges.keys() {
        visit(v, edges, &mut seen, &mut order);
    }
    let mut reversed: BTreeMap<Module, BTreeSet<Module>> = BTreeMap::new();
    for (v, ws) in edges {
        for w in ws {
            reversed.entry(w.clone()).or_default().insert(v.clone());
        }
    }
    let mut assigned = BTreeSet::new();
    let mut out = Vec::new();
    for v in order.iter().rev() {
        let mut comp = Vec::new();
        visit(v, &reversed, &mut assigned, &mut comp);
        if comp.len() > 1 {
            comp.sort();
            out.push(comp);
        }
    }
    out
}

fn show(m: &Module) -> String {
    if m.is_empty() {
        "<root>".into()
    } else {
        m.join("/")
    }
}

#[test]
fn no_crate_has_an_import_cycle_between_its_files() {
    let mut found = Vec::new();
    for src in ["protocol/src", "server/engine/src", "server/src"] {
        for c in cycles(&graph(&repo().join(src))) {
            found.push(format!(
                "{src}: {}",
                c.iter().map(show).collect::<Vec<_>>().join(" ↔ ")
            ));
        }
    }
    assert!(found.is_empty(), "import cycles:\n{}", found.join("\n"));
}

#[test]
fn the_cycle_finder_finds_a_cycle_and_the_parent_child_rule_holds() {
    let dir = std::env::temp_dir().join(format!("tabletcal-arch-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(dir.join("a")).unwrap();
    std::fs::write(dir.join("lib.rs"), "pub mod a;\npub mod b;\n").unwrap();
    std::fs::write(
        dir.join("a/mod.rs"),
        "pub mod c;\npub use c::X;\nuse crate::b::{self, Y};\n",
    )
    .unwrap();
    std::fs::write(
        dir.join("a/c.rs"),
        "use super::Z; // a child using its parent\n",
    )
    .unwrap();
    std::fs::write(dir.join("b.rs"), "pub fn f() { crate::a::c::g(); }\n").unwrap();
    let g = graph(&dir);
    let cs = cycles(&g);
    assert_eq!(cs.len(), 1, "{g:?}");
    assert_eq!(
        cs[0].iter().map(show).collect::<Vec<_>>(),
        ["a", "a/c", "b"]
    );
    // Without b's call into a/c, nothing is circular: a → b only, a/c → a is
    // a child leaning on its parent.
    std::fs::write(dir.join("b.rs"), "pub fn f() {}\n").unwrap();
    assert!(cycles(&graph(&dir)).is_empty());
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn the_engine_depends_on_no_runtime_logging_or_io() {
    let manifest = std::fs::read_to_string(repo().join("server/engine/Cargo.toml")).unwrap();
    let deps = manifest
        .split("[dependencies]")
        .nth(1)
        .expect("the engine has a [dependencies] table")
        .split("\n[")
        .next()
        .unwrap_or("");
    for banned in [
        "tokio",
        "axum",
        "hyper",
        "tower",
        "tracing",
        "reqwest",
        "tungstenite",
    ] {
        assert!(
            !deps.lines().any(|l| l.trim_start().starts_with(banned)),
            "the engine's Cargo.toml depends on {banned}"
        );
    }
    for (m, file) in modules(&repo().join("server/engine/src")) {
        let code = code(&std::fs::read_to_string(&file).unwrap());
        for banned in [
            "std::fs",
            "std::net",
            "std::process",
            "println!",
            "eprintln!",
            "tracing::",
        ] {
            assert!(
                !code.contains(banned),
                "engine module {} uses {banned}",
                show(&m)
            );
        }
    }
}

#[test]
fn no_source_file_is_over_700_lines_without_a_reason() {
    let mut long = Vec::new();
    for src in ["protocol/src", "server/engine/src", "server/src"] {
        for file in modules(&repo().join(src)).values() {
            let text = std::fs::read_to_string(file).unwrap();
            let lines = text
                .split("#[cfg(test)]")
                .next()
                .unwrap_or("")
                .lines()
                .count();
            let reason = text
                .lines()
                .take_while(|l| l.starts_with("//!"))
                .any(|l| l.contains("Long because"));
            if lines > MAX_LINES && !reason {
                long.push(format!(
                    "{} ({lines} lines)",
                    file.strip_prefix(repo()).unwrap().display()
                ));
            }
        }
    }
    assert!(
        long.is_empty(),
        "over {MAX_LINES} lines with no `//! Long because …` in the header:\n{}",
        long.join("\n")
    );
}

/// README points at the tests and modules behind its figures as
/// `` `module::name` `` (`…` for a name cut short). Each must name something
/// that exists: a test in `tests/it/module.rs` (the name, or its beginning),
/// or else a function, module, constant or type of that name in the code.
#[test]
fn every_test_and_module_the_readme_names_exists() {
    let root = repo();
    let text = std::fs::read_to_string(root.join("README.md")).expect("README.md");
    // Prose only: fenced blocks' ``` would shift which pieces are code.
    let mut fenced = false;
    let readme: String = text
        .lines()
        .filter(|l| {
            if l.trim_start().starts_with("```") {
                fenced = !fenced;
                return false;
            }
            !fenced
        })
        .collect::<Vec<_>>()
        .join("\n");
    let code: Vec<(PathBuf, String)> = ["server", "protocol"]
        .iter()
        .flat_map(|d| rust_files(&root.join(d)))
        .map(|p| {
            let text = std::fs::read_to_string(&p).expect("a source file");
            (p, text)
        })
        .collect();
    let mut missing = Vec::new();
    let mut checked = 0;
    for span in readme.split('`').skip(1).step_by(2) {
        let (path, cut) = match span.strip_suffix('…') {
            Some(p) => (p, true),
            None => (span, false),
        };
        // `a::b…` with a lowercase first segment: a Rust path, not prose.
        let parts: Vec<&str> = path.split("::").collect();
        let ident =
            |w: &&str| !w.is_empty() && w.chars().all(|c| c.is_ascii_alphanumeric() || c == '_');
        let lowercase = parts[0]
            .chars()
            .all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '_');
        if parts.len() < 2 || !parts.iter().all(ident) || !lowercase {
            continue;
        }
        checked += 1;
        let name = parts[parts.len() - 1];
        let test_file = root.join("tests/it").join(format!("{}.rs", parts[0]));
        let defines = |text: &str| {
            let fns = text.match_indices("fn ").any(|(i, _)| {
                let rest = &text[i + 3..];
                rest.starts_with(name)
                    && (cut
                        || !rest[name.len()..]
                            .starts_with(|c: char| c.is_alphanumeric() || c == '_'))
            });
            fns || [
                format!("mod {name};"),
                format!("mod {name} {{"),
                format!("const {name}:"),
                format!("struct {name}"),
                format!("enum {name}"),
            ]
            .iter()
            .any(|d| text.contains(d.as_str()))
        };
        let in_tests =
            parts.len() == 2 && std::fs::read_to_string(&test_file).is_ok_and(|t| defines(&t));
        let in_code = code
            .iter()
            .any(|(p, t)| defines(t) || p.file_stem().is_some_and(|s| s == name));
        if !(in_tests || in_code) {
            missing.push(span.to_owned());
        }
    }
    eprintln!("README names {checked} tests and modules");
    assert!(checked >= 20, "only {checked} names found in README");
    assert!(
        missing.is_empty(),
        "README names what does not exist: {missing:?}"
    );
}
