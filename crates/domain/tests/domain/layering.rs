//! The planner's files import each other without a cycle, and none imports from its parent
//! module (`planner/mod.rs` only declares and re-exports): the layering its module docs
//! describe is what the code does.

use std::collections::BTreeMap;
use std::path::Path;

/// The sibling modules a planner file names through `super::` outside its tests.
fn imports(source: &str, modules: &[String]) -> Result<Vec<String>, String> {
    let code = source.split("#[cfg(test)]").next().unwrap_or(source);
    let mut found = Vec::new();
    for (i, _) in code.match_indices("super::") {
        let rest = &code[i + "super::".len()..];
        let name: String = rest
            .chars()
            .take_while(|c| c.is_alphanumeric() || *c == '_' || *c == '{')
            .collect();
        if modules.contains(&name) {
            found.push(name);
        } else {
            return Err(format!("imports `super::{name}` from the parent module"));
        }
    }
    found.sort();
    found.dedup();
    Ok(found)
}

type Graph = BTreeMap<String, Vec<String>>;

/// A cycle of `graph` (its nodes in order, the first repeated at the end), if it has one.
fn find_cycle(graph: &Graph) -> Option<Vec<String>> {
    fn visit(
        node: &str,
        graph: &Graph,
        path: &mut Vec<String>,
        done: &mut Vec<String>,
    ) -> Option<Vec<String>> {
        if done.iter().any(|d| d == node) {
            return None;
        }
        if let Some(start) = path.iter().position(|p| p == node) {
            let mut cycle = path[start..].to_vec();
            cycle.push(node.to_owned());
            return Some(cycle);
        }
        path.push(node.to_owned());
        for next in graph.get(node).into_iter().flatten() {
            if let Some(cycle) = visit(next, graph, path, done) {
                return Some(cycle);
            }
        }
        path.pop();
        done.push(node.to_owned());
        None
    }
    let mut done = Vec::new();
    graph
        .keys()
        .find_map(|node| visit(node, graph, &mut Vec::new(), &mut done))
}

#[test]
fn planner_files_import_each_other_without_a_cycle() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("src/planner");
    let mut sources = BTreeMap::new();
    for entry in std::fs::read_dir(&dir).expect("src/planner is readable") {
        let path = entry.expect("directory entry").path();
        let name = path.file_stem().unwrap().to_string_lossy().into_owned();
        if name != "mod" {
            sources.insert(name, std::fs::read_to_string(&path).expect("readable"));
        }
    }
    let modules: Vec<String> = sources.keys().cloned().collect();
    assert!(modules.len() >= 10, "found {modules:?}");
    let mut graph = Graph::new();
    for (name, source) in &sources {
        let edges = imports(source, &modules).unwrap_or_else(|e| panic!("{name}.rs {e}"));
        graph.insert(name.clone(), edges);
    }
    if let Some(cycle) = find_cycle(&graph) {
        panic!("import cycle: {}", cycle.join(" -> "));
    }
    // The bottom layer imports no sibling at all.
    assert!(graph["problem"].is_empty(), "{:?}", graph["problem"]);
    assert!(graph["outcome"].is_empty(), "{:?}", graph["outcome"]);
}

#[test]
fn a_cycle_and_a_parent_import_are_caught() {
    let modules = vec!["a".to_owned(), "b".to_owned()];
    assert_eq!(imports("use super::b::X;", &modules), Ok(vec!["b".into()]));
    assert!(imports("use super::PlanError;", &modules).is_err());
    let graph: Graph = [("a", vec!["b"]), ("b", vec!["c"]), ("c", vec!["a"])]
        .into_iter()
        .map(|(k, v)| (k.to_owned(), v.into_iter().map(String::from).collect()))
        .collect();
    assert_eq!(find_cycle(&graph).unwrap(), ["a", "b", "c", "a"]);
    // Tests may import anything.
    assert_eq!(
        imports("#[cfg(test)]\nmod tests { use super::*; }", &modules),
        Ok(vec![])
    );
}
