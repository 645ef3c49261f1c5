//! Layers point one way: every `crate::` path in `src/` (and every `super::`
//! path to a sibling file) leads to a module of a lower layer than the file's
//! own, in the order that src/lib.rs states under `# Layers`. Reads the source
//! files only; builds and runs nothing.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

const ROOT: &str = env!("CARGO_MANIFEST_DIR");

/// The stated order: each entry (`kernels`, `vk::profiler`) with its layer.
struct Layers {
    entries: Vec<(Vec<String>, usize)>,
    /// Each layer's entries, for the messages.
    names: Vec<String>,
}

impl Layers {
    /// The numbered list after `//! # Layers` in src/lib.rs: `//! N. `a`, `b`: ...`,
    /// the entries being the backquoted names before the first colon.
    fn parse(lib_rs: &str) -> Layers {
        let mut entries = Vec::new();
        let mut names = Vec::new();
        let mut in_section = false;
        for line in lib_rs.lines() {
            let Some(doc) = line.strip_prefix("//!") else {
                continue;
            };
            let doc = doc.trim();
            if doc.starts_with('#') {
                in_section = doc == "# Layers";
                continue;
            }
            if !in_section {
                continue;
            }
            let Some((num, rest)) = doc.split_once(". ") else {
                continue;
            };
            let Ok(num) = num.parse::<usize>() else {
                continue;
            };
            assert_eq!(num, names.len() + 1, "src/lib.rs: layer {num} out of order");
            let head = rest.split_once(": ").map_or(rest, |(h, _)| h);
            let layer: Vec<String> = head
                .split(',')
                .map(|n| n.trim().trim_matches('`').to_string())
                .filter(|n| !n.is_empty())
                .collect();
            assert!(!layer.is_empty(), "src/lib.rs: layer {num} names no module");
            for n in &layer {
                entries.push((n.split("::").map(String::from).collect(), num));
            }
            names.push(layer.join(", "));
        }
        assert!(!entries.is_empty(), "src/lib.rs states no `# Layers` list");
        Layers { entries, names }
    }

    /// The entry a module path falls under: the longest one that is a prefix of it.
    fn entry(&self, path: &[String]) -> Option<(usize, usize)> {
        self.entries
            .iter()
            .enumerate()
            .filter(|(_, (e, _))| path.starts_with(e))
            .max_by_key(|(_, (e, _))| e.len())
            .map(|(i, (_, layer))| (i, *layer))
    }

    fn describe(&self, path: &[String]) -> String {
        match self.entry(path) {
            Some((_, layer)) => format!("layer {layer}: {}", self.names[layer - 1]),
            None => "no layer".into(),
        }
    }
}

/// The crate as the check sees it: its top-level modules, each file's module
/// path, and the root's other names (re-exports, exported macros) with the
/// module they come from.
struct Tree {
    modules: BTreeSet<String>,
    root_items: BTreeMap<String, Vec<String>>,
    /// Each module path that has a file.
    files: BTreeSet<Vec<String>>,
}

/// `src/a/b.rs` -> `a::b`, `src/a/mod.rs` -> `a`; `None` for src/lib.rs and src/bin.
fn module_path(rel: &Path) -> Option<Vec<String>> {
    let mut parts: Vec<String> = rel
        .iter()
        .map(|p| p.to_string_lossy().into_owned())
        .collect();
    if parts.first().map(String::as_str) == Some("bin") {
        return None;
    }
    let last = parts.pop()?;
    let stem = last.strip_suffix(".rs")?;
    if stem != "mod" {
        parts.push(stem.to_string());
    }
    if parts == ["lib"] || parts.is_empty() {
        return None;
    }
    Some(parts)
}

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    let mut entries: Vec<_> = std::fs::read_dir(dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.unwrap().path())
        .collect();
    entries.sort();
    for p in entries {
        if p.is_dir() {
            rust_files(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

/// The source with comments and the insides of string and char literals blanked
/// (newlines kept, so offsets keep their lines).
fn code_only(src: &str) -> String {
    let b = src.as_bytes();
    let mut out = b.to_vec();
    let blank = |out: &mut Vec<u8>, from: usize, to: usize| {
        for c in &mut out[from..to] {
            if *c != b'\n' {
                *c = b' ';
            }
        }
    };
    let mut i = 0;
    while i < b.len() {
        match b[i] {
            b'/' if b.get(i + 1) == Some(&b'/') => {
                let end = src[i..].find('\n').map_or(b.len(), |e| i + e);
                blank(&mut out, i, end);
                i = end;
            }
            b'/' if b.get(i + 1) == Some(&b'*') => {
                let (mut depth, mut j) = (1, i + 2);
                while j < b.len() && depth > 0 {
                    if b[j..].starts_with(b"/*") {
                        depth += 1;
                        j += 2;
                    } else if b[j..].starts_with(b"*/") {
                        depth -= 1;
                        j += 2;
                    } else {
                        j += 1;
                    }
                }
                blank(&mut out, i, j);
                i = j;
            }
            b'r' if (i == 0 || !is_ident(b[i - 1]))
                && matches!(b.get(i + 1), Some(b'"') | Some(b'#')) =>
            {
                let hashes = b[i + 1..].iter().take_while(|&&c| c == b'#').count();
                if b.get(i + 1 + hashes) != Some(&b'"') {
                    i += 1;
                    continue;
                }
                let close: Vec<u8> = std::iter::once(b'"')
                    .chain(std::iter::repeat_n(b'#', hashes))
                    .collect();
                let start = i + 2 + hashes;
                let end = b[start..]
                    .windows(close.len())
                    .position(|w| w == close.as_slice())
                    .map_or(b.len(), |p| start + p);
                blank(&mut out, start, end);
                i = (end + close.len()).min(b.len());
            }
            b'"' => {
                let mut j = i + 1;
                while j < b.len() && b[j] != b'"' {
                    j += if b[j] == b'\\' { 2 } else { 1 };
                }
                blank(&mut out, i + 1, j.min(b.len()));
                i = j + 1;
            }
            // A char literal ('x', '\n', '\u{..}'), not a lifetime.
            b'\'' => {
                let end = if b.get(i + 1) == Some(&b'\\') {
                    b[i + 2..]
                        .iter()
                        .position(|&c| c == b'\'')
                        .map(|p| i + 2 + p)
                } else {
                    let ch = src[i + 1..].chars().next().map_or(1, char::len_utf8);
                    (b.get(i + 1 + ch) == Some(&b'\'')).then_some(i + 1 + ch)
                };
                match end {
                    Some(e) => {
                        blank(&mut out, i + 1, e);
                        i = e + 1;
                    }
                    None => i += 1,
                }
            }
            _ => i += 1,
        }
    }
    // Whole characters are blanked, so the text stays UTF-8.
    String::from_utf8(out).expect("blanked source is UTF-8")
}

fn is_ident(c: u8) -> bool {
    c.is_ascii_alphanumeric() || c == b'_'
}

/// The paths of a `use` tree or an expression path starting at `s[*i]`
/// (after `crate::`): `a::b`, `a::{b, c::d}`, `a::{self, b}`, `a::*`.
fn parse_tree(s: &[u8], i: &mut usize, prefix: &[String], out: &mut Vec<Vec<String>>) {
    let skip_ws = |i: &mut usize| {
        while *i < s.len() && s[*i].is_ascii_whitespace() {
            *i += 1;
        }
    };
    skip_ws(i);
    if *i < s.len() && s[*i] == b'{' {
        *i += 1;
        loop {
            skip_ws(i);
            if *i >= s.len() || s[*i] == b'}' {
                *i += 1;
                return;
            }
            parse_tree(s, i, prefix, out);
            skip_ws(i);
            // Skip `as name` and anything else up to the next item.
            while *i < s.len() && s[*i] != b',' && s[*i] != b'}' {
                *i += 1;
            }
            if *i < s.len() && s[*i] == b',' {
                *i += 1;
            }
        }
    }
    if *i < s.len() && s[*i] == b'*' {
        *i += 1;
        out.push(prefix.to_vec());
        return;
    }
    let start = *i;
    while *i < s.len() && is_ident(s[*i]) {
        *i += 1;
    }
    let ident = String::from_utf8_lossy(&s[start..*i]).into_owned();
    if ident.is_empty() {
        out.push(prefix.to_vec());
        return;
    }
    if ident == "self" {
        out.push(prefix.to_vec());
        return;
    }
    let mut path = prefix.to_vec();
    path.push(ident);
    if s[*i..].starts_with(b"::") {
        *i += 2;
        parse_tree(s, i, &path, out);
    } else {
        out.push(path);
    }
}

/// One path that breaks the order.
#[derive(Debug)]
struct Violation {
    line: usize,
    message: String,
}

/// Every `crate::` path of `src` (a file of module `module`), and `super::`
/// paths to a sibling file, checked against the layers.
fn check_file(tree: &Tree, layers: &Layers, module: &[String], src: &str) -> Vec<Violation> {
    let code = code_only(src);
    let b = code.as_bytes();
    let line_of = |at: usize| code[..at].matches('\n').count() + 1;
    let Some((own_entry, own_layer)) = layers.entry(module) else {
        return vec![Violation {
            line: 1,
            message: format!(
                "`{}` has no layer: add it to the list in src/lib.rs (`# Layers`)",
                module.join("::")
            ),
        }];
    };
    let mut found = Vec::new();
    for (start, prefix) in [("crate::", "crate"), ("super::", "super")] {
        let mut from = 0;
        while let Some(p) = code[from..].find(start) {
            let at = from + p;
            from = at + start.len();
            if at > 0 && (is_ident(b[at - 1]) || b[at - 1] == b':') {
                continue;
            }
            let mut i = at + start.len();
            let mut paths = Vec::new();
            parse_tree(b, &mut i, &[], &mut paths);
            for path in paths {
                let Some(first) = path.first() else {
                    continue;
                };
                let resolved: Vec<String> = if prefix == "crate" {
                    if tree.modules.contains(first) {
                        path.clone()
                    } else if let Some(m) = tree.root_items.get(first) {
                        m.iter().chain(&path[1..]).cloned().collect()
                    } else {
                        found.push(Violation {
                            line: line_of(at),
                            message: format!(
                                "crate::{} is neither a module nor a re-export of src/lib.rs",
                                path.join("::")
                            ),
                        });
                        continue;
                    }
                } else {
                    // `super::x` from a file is its parent's `x`, where `x` is
                    // a sibling file (else it is an item, or, inside an inline
                    // module, the file itself: the same module either way).
                    let parent = &module[..module.len() - 1];
                    let sibling: Vec<String> = parent.iter().chain([first]).cloned().collect();
                    if !tree.files.contains(&sibling) || sibling == module {
                        continue;
                    }
                    parent.iter().chain(&path).cloned().collect()
                };
                let Some((entry, layer)) = layers.entry(&resolved) else {
                    continue;
                };
                if entry != own_entry && layer >= own_layer {
                    found.push(Violation {
                        line: line_of(at),
                        message: format!(
                            "{} ({}) uses {prefix}::{} ({}); a module may use only the \
                             layers below its own (src/lib.rs, `# Layers`)",
                            module.join("::"),
                            layers.describe(module),
                            path.join("::"),
                            layers.describe(&resolved),
                        ),
                    });
                }
            }
        }
    }
    found
}

/// One file of `src/`: its path under `src/`, its module path and its text.
struct SourceFile {
    rel: PathBuf,
    module: Vec<String>,
    text: String,
}

fn load() -> (Tree, Layers, Vec<SourceFile>) {
    let src_dir = Path::new(ROOT).join("src");
    let lib_rs = std::fs::read_to_string(src_dir.join("lib.rs")).unwrap();
    let layers = Layers::parse(&lib_rs);
    let mut modules = BTreeSet::new();
    let mut root_items = BTreeMap::new();
    for line in lib_rs.lines() {
        let decl = line
            .strip_prefix("pub mod ")
            .or_else(|| line.strip_prefix("mod "));
        if let Some(d) = decl {
            let name: String = d
                .chars()
                .take_while(|c| c.is_alphanumeric() || *c == '_')
                .collect();
            modules.insert(name);
        }
        // `pub use error::{Error, Result};`: the names, and the module they are in.
        if let Some(u) = line.strip_prefix("pub use ") {
            let mut paths = Vec::new();
            parse_tree(u.as_bytes(), &mut 0, &[], &mut paths);
            for p in paths {
                if let Some((last, module)) = p.split_last() {
                    root_items.insert(last.clone(), module.to_vec());
                }
            }
        }
    }
    let mut paths = Vec::new();
    rust_files(&src_dir, &mut paths);
    let mut files = Vec::new();
    for p in paths {
        let rel = p.strip_prefix(&src_dir).unwrap().to_path_buf();
        let Some(module) = module_path(&rel) else {
            continue;
        };
        if !modules.contains(&module[0]) {
            continue;
        }
        let text = std::fs::read_to_string(&p).unwrap();
        // `#[macro_export] macro_rules! name` sits at the root as `crate::name`.
        let mut lines = text.lines().peekable();
        while let Some(l) = lines.next() {
            if l.trim() == "#[macro_export]" {
                if let Some(name) = lines
                    .peek()
                    .and_then(|n| n.trim().strip_prefix("macro_rules! "))
                {
                    let name: String = name
                        .chars()
                        .take_while(|c| c.is_alphanumeric() || *c == '_')
                        .collect();
                    root_items.insert(name, module.clone());
                }
            }
        }
        files.push(SourceFile { rel, module, text });
    }
    let tree = Tree {
        modules,
        root_items,
        files: files.iter().map(|f| f.module.clone()).collect(),
    };
    (tree, layers, files)
}

#[test]
fn every_module_has_a_layer() {
    let (tree, layers, _) = load();
    let top: BTreeSet<String> = layers
        .entries
        .iter()
        .filter(|(e, _)| e.len() == 1)
        .map(|(e, _)| e[0].clone())
        .collect();
    let missing: Vec<_> = tree.modules.difference(&top).collect();
    assert!(
        missing.is_empty(),
        "modules with no layer in src/lib.rs (`# Layers`): {missing:?}"
    );
    let unknown: Vec<_> = top.difference(&tree.modules).collect();
    assert!(
        unknown.is_empty(),
        "src/lib.rs `# Layers` names no such module: {unknown:?}"
    );
    for (entry, _) in layers.entries.iter().filter(|(e, _)| e.len() > 1) {
        assert!(
            tree.files.contains(entry),
            "src/lib.rs `# Layers` names `{}`, which has no file",
            entry.join("::")
        );
    }
}

#[test]
fn layers_point_one_way() {
    let (tree, layers, files) = load();
    let mut report = Vec::new();
    for f in &files {
        for v in check_file(&tree, &layers, &f.module, &f.text) {
            report.push(format!("src/{}:{}: {}", f.rel.display(), v.line, v.message));
        }
    }
    assert!(
        report.is_empty(),
        "{} path(s) point up the layers:\n{}",
        report.len(),
        report.join("\n")
    );
}

/// The check itself: a path up is caught with its line, whatever its form;
/// comments, strings and paths down are not.
#[test]
fn a_path_up_is_caught() {
    let (tree, layers, _) = load();
    let module = |m: &str| m.split("::").map(String::from).collect::<Vec<_>>();
    let lines = |m: &str, src: &str| -> Vec<usize> {
        check_file(&tree, &layers, &module(m), src)
            .iter()
            .map(|v| v.line)
            .collect()
    };
    let src = "use crate::vk::Context;\n\
               // use crate::bench::timed;\n\
               let s = \"crate::nerf\";\n\
               use crate::bench::timed;\n\
               use crate::{error::Result,\n    nerf::trainer::Trainer};\n\
               let t = crate::geometry::points::ray_depth(r);\n";
    assert_eq!(lines("kernels::mlp_fast", src), [4, 5, 7]);
    // Within vk: the profiler lies below the context, not the other way.
    assert_eq!(lines("vk::profiler", "use super::context::Inner;\n"), [1]);
    assert!(lines("vk::context", "use super::profiler::Profiler;\n").is_empty());
    // Peers of one layer do not use each other; a module uses itself.
    assert_eq!(lines("data", "use crate::vk::Buffer;\n"), [1]);
    assert!(lines("kernels::dense", "use crate::kernels::mlp_fast::X;\n").is_empty());
    // Root re-exports and exported macros count as their modules.
    assert!(lines("kernels::adam", "use crate::{push_constants, Result};\n").is_empty());
    assert_eq!(lines("io", "crate::push_constants! {}\n"), [1]);
    // The oracles lie below the kernels; an inline module's `super::*` is its file.
    assert_eq!(
        lines(
            "oracle::hash_encode",
            "use crate::kernels::hash_encode::L;\n"
        ),
        [1]
    );
    assert!(lines("vk::profiler", "mod tests {\n    use super::*;\n}\n").is_empty());
    // A path to nothing the check knows fails too.
    assert_eq!(lines("kernels::adam", "use crate::nowhere::X;\n"), [1]);
}
