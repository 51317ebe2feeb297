//! The crate's top-level modules import one way: each only from the layers below its own, so
//! no two of them import each other and the hardware and perception modules know nothing of
//! the control, the store or the web. The check reads every `crate::` path in the modules'
//! code (comments and unit tests left out); a new module must be given its layer here.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Lowest first. A module may import from the layers before its own, none from its own or after.
const LAYERS: &[&[&str]] = &[
    &["units", "validate", "provenance", "private_files", "os", "supervisor"],
    &["clock", "domain", "http", "alloc_count"],
    &["sensor", "servo", "store"],
    &["perception", "auth"],
    &["control"],
    &["trigger", "eval"],
    &["sim"],
    &["closed_loop", "api"],
    &["config"],
    &["app"],
];

fn layer_of(module: &str) -> Option<usize> {
    LAYERS.iter().position(|layer| layer.contains(&module))
}

/// A file's code without its comments and its unit-test module.
fn code(path: &Path) -> String {
    let text = std::fs::read_to_string(path).unwrap();
    let text = match text.find("#[cfg(test)]\nmod tests") {
        Some(at) => &text[..at],
        None => &text[..],
    };
    text.lines()
        .filter(|l| !l.trim_start().starts_with("//"))
        .map(|l| l.split(" // ").next().unwrap())
        .collect::<Vec<_>>()
        .join("\n")
}

fn rust_files(path: &Path, into: &mut Vec<PathBuf>) {
    if path.is_dir() {
        for entry in std::fs::read_dir(path).unwrap() {
            rust_files(&entry.unwrap().path(), into);
        }
    } else if path.is_file() && path.extension().is_some_and(|e| e == "rs") {
        into.push(path.to_path_buf());
    }
}

/// Each top-level module of the library and the modules it imports, with where.
fn imports() -> BTreeMap<String, BTreeMap<String, Vec<String>>> {
    let server = Path::new(env!("CARGO_MANIFEST_DIR")).join("server");
    let lib = std::fs::read_to_string(server.join("lib.rs")).unwrap();
    let mut all = BTreeMap::new();
    for line in lib.lines() {
        let Some(name) = line.trim().strip_prefix("pub mod ").or(line.trim().strip_prefix("mod ")) else { continue };
        let name = name.trim_end_matches(';').to_string();
        let mut files = Vec::new();
        rust_files(&server.join(format!("{name}.rs")), &mut files);
        rust_files(&server.join(&name), &mut files);
        let mut found: BTreeMap<String, Vec<String>> = BTreeMap::new();
        for file in files {
            let code = code(&file);
            assert!(!code.contains("crate::{"), "{}: name each module in a path of its own", file.display());
            for (at, _) in code.match_indices("crate::") {
                let used: String = code[at + 7..].chars().take_while(|c| c.is_alphanumeric() || *c == '_').collect();
                if used != name {
                    let place = file.strip_prefix(&server).unwrap().display().to_string();
                    found.entry(used).or_default().push(place);
                }
            }
        }
        all.insert(name, found);
    }
    all
}

#[test]
fn every_module_imports_only_from_the_layers_below_it() {
    let all = imports();
    assert!(all.len() > 20, "the modules are read from lib.rs: {:?}", all.keys());
    let mut wrong = Vec::new();
    for (module, uses) in &all {
        let Some(own) = layer_of(module) else {
            wrong.push(format!("`{module}` has no layer: give it one in tests/layers.rs"));
            continue;
        };
        for (used, places) in uses {
            match layer_of(used) {
                Some(theirs) if theirs < own => {}
                _ => wrong.push(format!("`{module}` imports `{used}` (its layer or above) in {places:?}")),
            }
        }
    }
    assert!(wrong.is_empty(), "imports against the layers:\n{}", wrong.join("\n"));
}

#[test]
fn the_check_sees_an_import_from_above() {
    // The control thread is known to import the sensor: the check reads the paths it judges.
    let all = imports();
    assert!(all["control"].contains_key("sensor"), "{:?}", all["control"].keys());
    assert!(layer_of("sensor") < layer_of("control"));
}
