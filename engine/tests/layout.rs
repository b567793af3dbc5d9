//! The engine's arrangement holds: no module imports another that imports
//! it back, directly or through others (an import loop), so each module can
//! be read, tested and moved on its own. Read from the sources: every
//! `crate::<module>` outside the test modules and comments is an import of
//! that module.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

/// The source files of engine module `module` at `path`: the file itself,
/// or every file of its folder (`mod.rs` and its parts, at any depth).
fn files_of(path: &Path, out: &mut Vec<std::path::PathBuf>) {
    if path.is_dir() {
        for entry in std::fs::read_dir(path).expect("module folder") {
            files_of(&entry.expect("entry").path(), out);
        }
    } else if path.extension().is_some_and(|e| e == "rs") {
        out.push(path.to_path_buf());
    }
}

/// Each engine module and the modules it uses. A module kept in a folder is
/// one module: its parts' imports are its imports.
fn imports() -> BTreeMap<String, BTreeSet<String>> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut graph = BTreeMap::new();
    for entry in std::fs::read_dir(&dir).expect("engine/src") {
        let path = entry.expect("entry").path();
        if !path.is_dir() && path.extension().is_none_or(|e| e != "rs") {
            continue;
        }
        let module = path
            .file_stem()
            .expect("stem")
            .to_string_lossy()
            .into_owned();
        let mut files = Vec::new();
        files_of(&path, &mut files);
        let mut uses = BTreeSet::new();
        for file in files {
            let text = std::fs::read_to_string(&file).expect("source");
            // Comments (doc links among them) are not imports.
            let code: String = text
                .split("#[cfg(test)]")
                .next()
                .unwrap_or("")
                .lines()
                .filter(|l| !l.trim_start().starts_with("//"))
                .collect::<Vec<_>>()
                .join("\n");
            for (i, _) in code.match_indices("crate::") {
                let name: String = code[i + 7..]
                    .chars()
                    .take_while(|c| c.is_alphanumeric() || *c == '_')
                    .collect();
                if !name.is_empty() && name != module {
                    uses.insert(name);
                }
            }
        }
        graph
            .entry(module)
            .or_insert_with(BTreeSet::new)
            .extend(uses);
    }
    graph
}

/// A path from `from` back to `to` through `graph`, if there is one.
fn path_back(
    graph: &BTreeMap<String, BTreeSet<String>>,
    from: &str,
    to: &str,
    seen: &mut BTreeSet<String>,
) -> Option<Vec<String>> {
    for next in graph.get(from).into_iter().flatten() {
        if next == to {
            return Some(vec![next.clone()]);
        }
        if graph.contains_key(next) && seen.insert(next.clone()) {
            if let Some(mut p) = path_back(graph, next, to, seen) {
                p.insert(0, next.clone());
                return Some(p);
            }
        }
    }
    None
}

#[test]
fn no_engine_module_imports_itself_back() {
    let graph = imports();
    assert!(
        graph.len() > 10,
        "the engine's modules were read: {graph:?}"
    );
    assert!(
        graph["session"].contains("prepare") && graph["script"].contains("control"),
        "imports are found, in files and in folders: {graph:?}"
    );
    for module in graph.keys() {
        if let Some(p) = path_back(&graph, module, module, &mut BTreeSet::new()) {
            panic!("import loop: {module} -> {}", p.join(" -> "));
        }
    }
}

/// The module table of `lib.rs` and the README's layout name every engine
/// module there is, and no other: the map stays true to the code.
#[test]
fn the_module_tables_name_every_engine_module() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let modules: BTreeSet<String> = imports().into_keys().filter(|m| m != "lib").collect();
    let lib = std::fs::read_to_string(root.join("src/lib.rs")).expect("lib.rs");
    let tabled: BTreeSet<String> = lib
        .lines()
        .filter_map(|l| l.strip_prefix("//! | [`"))
        .filter_map(|l| l.split('`').next())
        .map(str::to_string)
        .collect();
    assert_eq!(tabled, modules, "the table in engine/src/lib.rs");
    let readme = std::fs::read_to_string(root.join("../README.md")).expect("README.md");
    let layout = readme
        .split("## Layout")
        .nth(1)
        .and_then(|s| s.split("devices/ ").next())
        .expect("the README's layout section");
    let named: BTreeSet<String> = layout
        .lines()
        .filter(|l| l.starts_with("  ") && !l.starts_with("   "))
        .flat_map(|l| l.split("   ").next().unwrap_or("").split_whitespace())
        .map(|m| m.trim_end_matches('/').to_string())
        .collect();
    assert_eq!(
        named, modules,
        "the engine's modules in the README's layout"
    );
}
