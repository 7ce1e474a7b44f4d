//! The library's folders are layers (src/lib.rs lists them): each may import only the layers
//! before it, so no two import each other. Read from the source's `crate::` paths, comments
//! left out; a new top-level module must take its place in `LAYERS`.

use std::collections::BTreeSet;
use std::path::Path;

/// Bottom to top.
const LAYERS: &[&str] = &[
    "error",
    "names",
    "problems",
    "fsutil",
    "simd",
    "env",
    "model",
    "agent",
    "checkpoint",
    "curriculum",
    "run_dir",
    "evaluation",
    "reporting",
    "train",
    "sweep",
    "study",
    "bench",
];

/// Every `.rs` file under `path` (or `path` itself), comments stripped.
fn sources(path: &Path, out: &mut Vec<(String, String)>) {
    if path.is_dir() {
        for entry in std::fs::read_dir(path).unwrap() {
            sources(&entry.unwrap().path(), out);
        }
    } else if path.extension().is_some_and(|e| e == "rs") {
        let text = std::fs::read_to_string(path).unwrap();
        let code: Vec<&str> = text.lines().map(|l| l.split("//").next().unwrap()).collect();
        out.push((path.display().to_string(), code.join("\n")));
    }
}

/// The top-level modules `code` names through `crate::` (`crate::env::GameSpec`,
/// `crate::{agent, env}`, `crate::{Error, evaluation::stats::{a, b}}`): a path's first segment,
/// or in a group the first segment of each item at its top level.
fn imports(code: &str) -> BTreeSet<String> {
    let head = |s: &str| -> String {
        s.trim_start().chars().take_while(|c| c.is_alphanumeric() || *c == '_').collect()
    };
    let mut found = BTreeSet::new();
    for (i, _) in code.match_indices("crate::") {
        let rest = &code[i + "crate::".len()..];
        if !rest.starts_with('{') {
            found.insert(head(rest));
            continue;
        }
        let mut depth = 0;
        for (k, c) in rest.char_indices() {
            match c {
                '{' => depth += 1,
                '}' if depth == 1 => break,
                '}' => depth -= 1,
                _ => {}
            }
            if depth == 1 && (c == '{' || c == ',') {
                found.insert(head(&rest[k + 1..]));
            }
        }
    }
    found.remove("");
    found
}

#[test]
fn every_folder_imports_only_the_layers_below_it() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let rank = |m: &str| LAYERS.iter().position(|l| *l == m);
    let mut seen = BTreeSet::new();
    let mut wrong = Vec::new();
    for entry in std::fs::read_dir(&src).unwrap() {
        let path = entry.unwrap().path();
        let name = path.file_stem().unwrap().to_string_lossy().into_owned();
        if ["lib", "main", "cli"].contains(&name.as_str()) {
            continue; // the crate root, and the binary's commands
        }
        let own = rank(&name)
            .unwrap_or_else(|| panic!("src/{name} is in no layer: give it its place in LAYERS"));
        seen.insert(name.clone());
        let mut files = Vec::new();
        sources(&path, &mut files);
        for (file, code) in &files {
            for import in imports(code) {
                if let Some(r) = rank(&import)
                    && r >= own
                    && import != name
                {
                    wrong.push(format!("{file} imports `{import}`, a layer above `{name}`"));
                }
            }
        }
    }
    assert!(wrong.is_empty(), "{}", wrong.join("\n"));
    assert_eq!(seen.len(), LAYERS.len(), "every layer exists: {seen:?}");
}

#[test]
fn the_import_reader_reads_paths_and_groups() {
    let code = "use crate::env::GameSpec;\nuse crate::{Error, evaluation::stats::{a, b}, model};\nlet x = crate::fsutil::slug(s);";
    let found: Vec<String> = imports(code).into_iter().collect();
    assert_eq!(found, ["Error", "env", "evaluation", "fsutil", "model"]);
}
