//! The import graph that docs/architecture.md draws, kept true: every layer imports only
//! downward (app -> viz -> train -> arena), and inside every layer no two files import
//! each other, directly or around a circle (in `app`: each command owns its arguments,
//! and the pieces several commands share live in modules they all import).

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// A file's module path: src/arena/sim.rs -> arena::sim, src/app/control/mod.rs ->
/// app::control.
fn module_of(src: &Path, file: &Path) -> Vec<String> {
    let rel = file.strip_prefix(src).unwrap().with_extension("");
    let mut parts: Vec<String> = rel
        .components()
        .map(|c| c.as_os_str().to_string_lossy().into_owned())
        .collect();
    if parts.last().is_some_and(|p| p == "mod") {
        parts.pop();
    }
    parts
}

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for entry in std::fs::read_dir(dir).unwrap() {
        let p = entry.unwrap().path();
        if p.is_dir() {
            rust_files(&p, out);
        } else if p.extension().is_some_and(|e| e == "rs") {
            out.push(p);
        }
    }
}

/// The identifiers after `prefix` at every occurrence, e.g. `crate::train::learn::learner` ->
/// [train, learner] (a `{` group stops the path).
fn paths_after<'a>(text: &'a str, prefix: &'a str) -> impl Iterator<Item = Vec<String>> + 'a {
    text.match_indices(prefix).map(move |(i, _)| {
        text[i + prefix.len()..]
            .split("::")
            .map(|seg| {
                seg.chars()
                    .take_while(|c| c.is_alphanumeric() || *c == '_')
                    .collect::<String>()
            })
            .take_while(|s| !s.is_empty())
            .collect()
    })
}

/// Every source file's module path, joined: `train::learn::learner`. The pure crate's
/// files (crates/core: the arena and FlexDiff) count as the modules the main crate
/// re-exports them as (`arena::sim`, `train::curriculum::flexdiff`), and their
/// `crate::arena::` paths name the same modules.
fn file_modules(src: &Path) -> BTreeMap<String, PathBuf> {
    let core = src.parent().unwrap().join("crates/core/src");
    let mut out = BTreeMap::new();
    for (root, rename) in [
        (src.to_path_buf(), None),
        (core, Some(("flexdiff", "train::curriculum::flexdiff"))),
    ] {
        let mut files = vec![];
        rust_files(&root, &mut files);
        for f in files {
            let m = module_of(&root, &f);
            if m.is_empty() || m == ["main"] || m == ["lib"] {
                continue;
            }
            let mut name = m.join("::");
            if let Some((from, to)) = rename
                && name == from
            {
                name = to.to_string();
            }
            out.insert(name, f);
        }
    }
    out
}

/// file module -> the file modules it imports (`crate::train::learn::learner::Learner`
/// names `train::learn::learner`: the longest prefix that is a file), tests left out.
fn import_graph() -> BTreeMap<String, BTreeSet<String>> {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let modules = file_modules(&src);
    assert!(
        modules.contains_key("arena::sim") && modules.contains_key("train::curriculum::flexdiff")
    );
    let resolve = |path: &[String]| -> Option<String> {
        (1..=path.len())
            .rev()
            .map(|n| path[..n].join("::"))
            .find(|m| modules.contains_key(m))
    };
    let mut graph: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    for (from, file) in &modules {
        let module: Vec<String> = from.split("::").map(String::from).collect();
        let text = std::fs::read_to_string(file).unwrap();
        let code = text.split("#[cfg(test)]").next().unwrap();
        let is_mod_rs = file.file_name().is_some_and(|n| n == "mod.rs");
        let mut targets = BTreeSet::new();
        for p in paths_after(code, "crate::") {
            targets.insert(p);
        }
        for p in paths_after(code, "super::") {
            // super:: of a file is its parent module; of a mod.rs, the module above it.
            let keep = if is_mod_rs {
                module.len().saturating_sub(1)
            } else {
                module.len() - 1
            };
            let mut full: Vec<String> = module[..keep].to_vec();
            full.extend(p);
            targets.insert(full);
        }
        for t in targets {
            if let Some(to) = resolve(&t)
                && to != *from
            {
                graph.entry(from.clone()).or_default().insert(to);
            }
        }
        graph.entry(from.clone()).or_default();
    }
    graph
}

fn layer(module: &str) -> Option<usize> {
    ["arena", "train", "viz", "app"]
        .iter()
        .position(|l| module.split("::").next() == Some(l))
}

#[test]
fn every_layer_imports_only_the_layers_below_it() {
    let graph = import_graph();
    assert!(graph.contains_key("arena::sim") && graph.contains_key("train::learn::learner"));
    let mut upward = vec![];
    for (from, tos) in &graph {
        for to in tos {
            if let (Some(a), Some(b)) = (layer(from), layer(to))
                && b > a
            {
                upward.push(format!("{from} -> {to}"));
            }
        }
    }
    assert!(upward.is_empty(), "imports that go upward: {upward:#?}");
}

/// Files that import each other around a circle (Tarjan's strongly connected components
/// of more than one file).
fn circles(graph: &BTreeMap<String, BTreeSet<String>>) -> Vec<Vec<String>> {
    struct State<'a> {
        graph: &'a BTreeMap<String, BTreeSet<String>>,
        index: BTreeMap<&'a str, usize>,
        low: BTreeMap<&'a str, usize>,
        stack: Vec<&'a str>,
        on_stack: BTreeSet<&'a str>,
        found: Vec<Vec<String>>,
    }
    fn visit<'a>(s: &mut State<'a>, v: &'a str) {
        let i = s.index.len();
        s.index.insert(v, i);
        s.low.insert(v, i);
        s.stack.push(v);
        s.on_stack.insert(v);
        for w in s.graph.get(v).into_iter().flatten() {
            let w = w.as_str();
            if !s.index.contains_key(w) {
                visit(s, w);
                let lw = s.low[w];
                let lv = s.low.get_mut(v).unwrap();
                *lv = (*lv).min(lw);
            } else if s.on_stack.contains(w) {
                let iw = s.index[w];
                let lv = s.low.get_mut(v).unwrap();
                *lv = (*lv).min(iw);
            }
        }
        if s.low[v] == s.index[v] {
            let mut comp = vec![];
            while let Some(w) = s.stack.pop() {
                s.on_stack.remove(w);
                comp.push(w.to_string());
                if w == v {
                    break;
                }
            }
            if comp.len() > 1 {
                comp.sort();
                s.found.push(comp);
            }
        }
    }
    let mut s = State {
        graph,
        index: BTreeMap::new(),
        low: BTreeMap::new(),
        stack: vec![],
        on_stack: BTreeSet::new(),
        found: vec![],
    };
    for v in graph.keys() {
        if !s.index.contains_key(v.as_str()) {
            visit(&mut s, v);
        }
    }
    s.found
}

#[test]
fn no_two_files_import_each_other_in_a_circle() {
    let graph = import_graph();
    let inner: Vec<Vec<String>> = circles(&graph)
        .into_iter()
        .filter(|c| c.iter().all(|m| layer(m).is_some()))
        .collect();
    assert!(inner.is_empty(), "import circles: {inner:#?}");
    // The check sees a circle where there is one.
    let mut with_circle = graph.clone();
    with_circle
        .get_mut("arena::world")
        .unwrap()
        .insert("arena::sim".into());
    assert!(
        circles(&with_circle)
            .iter()
            .any(|c| c.contains(&"arena::sim".to_string()))
    );
    // And in the app: the sweep starts `clmarl train` runs, so a train command that
    // imported the sweep would close a circle.
    assert!(graph["app::sweep"].contains("app::train_cmd"));
    with_circle
        .get_mut("app::train_cmd")
        .unwrap()
        .insert("app::sweep".into());
    assert!(
        circles(&with_circle)
            .iter()
            .any(|c| c.contains(&"app::train_cmd".to_string()))
    );
}

/// The training folders in the order they may import each other (docs/architecture.md):
/// a folder imports only itself and the folders before it.
const TRAIN_FOLDERS: [&str; 5] = ["curriculum", "kernels", "config", "learn", "run"];

fn train_folder(module: &str) -> Option<usize> {
    let mut parts = module.split("::");
    (parts.next() == Some("train"))
        .then(|| parts.next())
        .flatten()
        .and_then(|f| TRAIN_FOLDERS.iter().position(|t| *t == f))
}

#[test]
fn the_training_folders_import_in_order_and_the_pure_ones_hold_no_tensors() {
    let graph = import_graph();
    let mut wrong = vec![];
    for (from, tos) in &graph {
        for to in tos {
            if let (Some(a), Some(b)) = (train_folder(from), train_folder(to))
                && b > a
            {
                wrong.push(format!("{from} -> {to}"));
            }
        }
    }
    assert!(
        wrong.is_empty(),
        "imports against the folders' order: {wrong:#?}"
    );
    // curriculum, kernels and config are pure: plain data in and out, no libtorch (the
    // device is named in config and opened in learn).
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let pure: Vec<(String, PathBuf)> = file_modules(&src)
        .into_iter()
        .filter(|(m, _)| train_folder(m).is_some_and(|f| f < 3))
        .collect();
    assert!(pure.len() >= 9, "{pure:?}");
    assert!(uses_tch("use tch::Tensor;") && !uses_tch("AfterSwitch::ClearWindow"));
    for (module, file) in pure {
        let text = std::fs::read_to_string(&file).unwrap();
        let code = text.split("#[cfg(test)]").next().unwrap();
        assert!(!uses_tch(code), "{module} uses tch");
    }
    // Every file of train lives in one of the folders.
    for m in graph
        .keys()
        .filter(|m| m.starts_with("train::") && *m != "train")
    {
        assert!(train_folder(m).is_some(), "{m} is in no folder");
    }
}

/// Whether code names the `tch` crate (`tch::`, not `AfterSwitch::`).
fn uses_tch(code: &str) -> bool {
    code.match_indices("tch::").any(|(i, _)| {
        !code[..i]
            .chars()
            .next_back()
            .is_some_and(|c| c.is_alphanumeric() || c == '_')
    })
}

/// Every function's name, file and length in lines (from its `fn` line to the closing
/// brace at the same indentation, as rustfmt lays them out).
fn function_lengths(dir: &Path) -> Vec<(usize, String)> {
    let mut files = vec![];
    rust_files(dir, &mut files);
    let mut out = vec![];
    for file in files {
        let text = std::fs::read_to_string(&file).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        for (i, line) in lines.iter().enumerate() {
            let body = line.trim_start();
            let indent = &line[..line.len() - body.len()];
            let mut words = body.split_whitespace().peekable();
            while words.peek().is_some_and(|w| {
                w.starts_with("pub") || ["const", "async", "unsafe", "extern", "\"C\""].contains(w)
            }) {
                words.next();
            }
            if words.next() != Some("fn") || line.trim_end().ends_with(';') {
                continue;
            }
            let close = format!("{indent}}}");
            if let Some(end) = lines[i + 1..].iter().position(|l| *l == close) {
                let name = words
                    .next()
                    .unwrap_or("?")
                    .split(['(', '<'])
                    .next()
                    .unwrap();
                out.push((end + 2, format!("{}: {name}", file.display())));
            }
        }
    }
    out
}

/// A reader holds a function whole: none is over 150 lines, and the passes of the
/// CGRPA kernel read as named steps of at most ~80.
#[test]
fn no_function_is_too_long_to_read_whole() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut long = vec![];
    for dir in ["src", "crates/core/src", "tests", "benches", "python/src"] {
        if root.join(dir).is_dir() {
            long.extend(
                function_lengths(&root.join(dir))
                    .into_iter()
                    .filter(|(n, _)| *n > 150),
            );
        }
    }
    assert!(long.is_empty(), "functions over 150 lines: {long:?}");
    let kernel = function_lengths(&root.join("src/train/kernels/cgrpa"));
    assert!(
        kernel.len() >= 15,
        "the kernel's functions are read: {kernel:?}"
    );
    let stages: Vec<_> = kernel
        .iter()
        .filter(|(n, name)| *n > 85 && !name.contains("mod.rs"))
        .collect();
    assert!(
        stages.is_empty(),
        "kernel stages over ~80 lines: {stages:?}"
    );
    // The reader itself sees a long function: this file's own longest is counted.
    let here = function_lengths(&root.join("tests"));
    assert!(
        here.iter()
            .any(|(n, name)| name.ends_with("layout.rs: function_lengths") && *n > 20)
    );
}
