//! The code map (`docs/architecture.md`) is the tree of `src/`, and its import rule holds:
//! every library module uses (through `crate::`) only modules listed before it.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

/// The page that holds the code map.
fn readme() -> String {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/architecture.md");
    std::fs::read_to_string(path).expect("docs/architecture.md")
}

/// The code map: the page after its `# Code map` title, up to the next heading.
fn code_map_section(page: &str) -> &str {
    let start = page.find("# Code map").expect("docs/architecture.md has a code map");
    let rest = &page[start + 2..];
    &rest[..rest.find("\n#").unwrap_or(rest.len())]
}

/// The files the code map's tree names, as paths relative to the repository.
fn mapped_files(section: &str) -> BTreeSet<PathBuf> {
    let tree = section.split("```").nth(1).expect("the code map's tree in a code block");
    let mut stack: Vec<String> = Vec::new();
    let mut files = BTreeSet::new();
    for line in tree.lines().filter(|l| !l.trim().is_empty()) {
        let indent = line.len() - line.trim_start().len();
        let name = line.split_whitespace().next().expect("an entry name");
        stack.truncate(indent / 2);
        if let Some(dir) = name.strip_suffix('/') {
            stack.push(dir.to_string());
        } else {
            let mut p: PathBuf = stack.iter().collect();
            p.push(name);
            assert!(files.insert(p.clone()), "the code map names {} twice", p.display());
        }
    }
    files
}

fn rust_files(dir: &Path, root: &Path, out: &mut BTreeSet<PathBuf>) {
    for entry in std::fs::read_dir(dir).expect("src/ lists") {
        let path = entry.expect("a directory entry").path();
        if path.is_dir() {
            rust_files(&path, root, out);
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.insert(path.strip_prefix(root).expect("under the root").to_path_buf());
        }
    }
}

#[test]
fn the_code_map_is_the_tree_of_src() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut actual = BTreeSet::new();
    rust_files(&root.join("src"), root, &mut actual);
    let mapped = mapped_files(code_map_section(&readme()));
    let missing: Vec<_> = actual.difference(&mapped).collect();
    let stale: Vec<_> = mapped.difference(&actual).collect();
    assert!(missing.is_empty() && stale.is_empty(), "not in the code map: {missing:?}; not in src/: {stale:?}");
}

/// The library's top-level modules in the code map's order (`1. a; b` lines, names in backticks).
fn layer_order(section: &str) -> Vec<String> {
    let mut order = Vec::new();
    for line in section.lines().filter(|l| l.split_once(". ").is_some_and(|(n, _)| n.parse::<u32>().is_ok())) {
        let mut parts = line.split('`');
        parts.next();
        while let (Some(name), Some(between)) = (parts.next(), parts.next()) {
            order.push(name.to_string());
            // Only the names before a parenthesised remark are modules of this line.
            if between.contains('(') {
                break;
            }
        }
    }
    order
}

/// The top-level modules a source text names as `crate::NAME`.
fn crate_uses(text: &str) -> BTreeSet<String> {
    text.match_indices("crate::")
        .map(|(i, _)| text[i + 7..].chars().take_while(|c| c.is_ascii_alphanumeric() || *c == '_').collect())
        .collect()
}

#[test]
fn library_modules_use_only_modules_listed_before_them() {
    let order = layer_order(code_map_section(&readme()));
    assert!(order.len() >= 10 && order.last().map(String::as_str) == Some("cli"), "layers: {order:?}");
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut files = BTreeSet::new();
    rust_files(&root.join("src"), root, &mut files);
    let mut violations = Vec::new();
    for file in files {
        let rel = file.strip_prefix("src").expect("under src");
        let top = rel
            .components()
            .next()
            .expect("a component")
            .as_os_str()
            .to_string_lossy()
            .trim_end_matches(".rs")
            .to_string();
        if matches!(top.as_str(), "lib" | "main" | "cli") {
            continue;
        }
        let rank = order.iter().position(|m| *m == top).unwrap_or_else(|| panic!("{top} is not in the import rule"));
        let text = std::fs::read_to_string(root.join(&file)).expect("a source file");
        for used in crate_uses(&text) {
            let used_rank =
                order.iter().position(|m| *m == used).unwrap_or_else(|| panic!("{used} is not in the rule"));
            if used_rank >= rank && used != top {
                violations.push(format!("{} uses crate::{used}", file.display()));
            }
        }
    }
    assert!(violations.is_empty(), "imports against the code map's rule: {violations:?}");
}

#[test]
fn the_rule_parser_reads_lines_and_remarks() {
    let section = "1. `a`; `b` (its `c` remark)\n2. `d`, `e`\nnot a rule `x`\n";
    assert_eq!(layer_order(section), ["a", "b", "d", "e"]);
    let used = crate_uses("use crate::io::x; crate::map::Map; crate::io");
    assert_eq!(used.into_iter().collect::<Vec<_>>(), ["io", "map"]);
}
