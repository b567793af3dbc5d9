//! The engine's arrangement holds: no module imports another that imports
//! it back, directly or through others (an import loop), so each module can
//! be read, tested and moved on its own. Read from the sources: every
//! `crate::<module>` outside the test modules is an import of that module.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

/// Each engine module and the modules it uses.
fn imports() -> BTreeMap<String, BTreeSet<String>> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut graph = BTreeMap::new();
    for entry in std::fs::read_dir(&dir).expect("engine/src") {
        let path = entry.expect("entry").path();
        if path.extension().is_none_or(|e| e != "rs") {
            continue;
        }
        let module = path
            .file_stem()
            .expect("stem")
            .to_string_lossy()
            .into_owned();
        let text = std::fs::read_to_string(&path).expect("source");
        let code = text.split("#[cfg(test)]").next().unwrap_or("");
        let mut uses = BTreeSet::new();
        for (i, _) in code.match_indices("crate::") {
            let name: String = code[i + 7..]
                .chars()
                .take_while(|c| c.is_alphanumeric() || *c == '_')
                .collect();
            if !name.is_empty() && name != module {
                uses.insert(name);
            }
        }
        graph.insert(module, uses);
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
        graph["session"].contains("prepare"),
        "imports are found: {graph:?}"
    );
    for module in graph.keys() {
        if let Some(p) = path_back(&graph, module, module, &mut BTreeSet::new()) {
            panic!("import loop: {module} -> {}", p.join(" -> "));
        }
    }
}
