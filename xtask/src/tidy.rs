//! The tidy checks, run as tests (`cargo test -p xtask`), as rust-analyzer's `xtask/src/tidy.rs`:
//! every Rust file starts with a `//!` line saying what it is for, and no file refers to a
//! document outside the repository or to a repository path that does not exist.

use std::path::{Path, PathBuf};

use crate::workspace_root;

/// Files under version control or about to be (git's view, untracked ignored files excluded).
fn repository_files() -> Vec<PathBuf> {
    let root = workspace_root();
    let out = std::process::Command::new("git")
        .current_dir(&root)
        .args(["ls-files", "--cached", "--others", "--exclude-standard", "-z"])
        .output()
        .expect("git runs in the workspace");
    assert!(out.status.success(), "git ls-files failed: {}", String::from_utf8_lossy(&out.stderr));
    out.stdout
        .split(|&b| b == 0)
        .filter(|p| !p.is_empty())
        .map(|p| root.join(String::from_utf8_lossy(p).as_ref()))
        .filter(|p| p.is_file())
        .collect()
}

/// Text files worth reading: sources, docs, configs and scripts.
fn text_files() -> Vec<(PathBuf, String)> {
    const TEXT: [&str; 8] = ["rs", "md", "toml", "py", "sh", "yaml", "yml", "json"];
    repository_files()
        .into_iter()
        .filter(|p| p.extension().and_then(|e| e.to_str()).is_some_and(|e| TEXT.contains(&e)))
        // Test fixtures are data, quoted as they were found.
        .filter(|p| !p.components().any(|c| c.as_os_str() == "fixtures"))
        .filter_map(|p| std::fs::read_to_string(&p).ok().map(|text| (p, text)))
        .collect()
}

fn relative(path: &Path) -> String {
    path.strip_prefix(workspace_root()).unwrap_or(path).display().to_string()
}

#[test]
fn every_rust_file_starts_with_a_module_doc_line() {
    let missing: Vec<String> = text_files()
        .into_iter()
        .filter(|(p, text)| p.extension().is_some_and(|e| e == "rs") && !text.starts_with("//!"))
        .map(|(p, _)| relative(&p))
        .collect();
    assert!(missing.is_empty(), "these files do not start with a `//!` line: {missing:#?}");
}

#[test]
fn no_file_cites_a_document_outside_the_repository() {
    // Spelled in two halves so that this file does not match itself.
    let banned = [["REFERENCE", ".md"].concat(), ["docs/", "REFERENCE"].concat(), ["../", "shared"].concat()];
    let mut found = Vec::new();
    for (path, text) in text_files() {
        for (n, line) in text.lines().enumerate() {
            if banned.iter().any(|b| line.contains(b.as_str())) {
                found.push(format!("{}:{}: {}", relative(&path), n + 1, line.trim()));
            }
        }
    }
    assert!(found.is_empty(), "references to documents that are not in the repository:\n{}", found.join("\n"));
}

/// Repository paths a text names: `docs/...`, `data-specs/...`, `crates/...`, `xtask/...` up to
/// the first character that cannot be part of a path.
fn cited_paths(text: &str) -> Vec<String> {
    const ROOTS: [&str; 4] = ["docs/", "data-specs/", "crates/", "xtask/"];
    let mut out = Vec::new();
    for (i, _) in text.char_indices() {
        let rest = &text[i..];
        let Some(root) = ROOTS.iter().find(|r| rest.starts_with(**r)) else { continue };
        // A path starts the word: not `foo/docs/...` or `target/...`.
        if text[..i].chars().next_back().is_some_and(|c| c.is_alphanumeric() || matches!(c, '/' | '_' | '-' | '.')) {
            continue;
        }
        let end =
            rest.find(|c: char| !(c.is_alphanumeric() || matches!(c, '/' | '_' | '-' | '.'))).unwrap_or(rest.len());
        let path = rest[..end].trim_end_matches(['.', '/']);
        if path.len() > root.len() && path.contains('.') || path.matches('/').count() >= 2 {
            out.push(path.to_string());
        }
    }
    out
}

#[test]
fn every_cited_repository_path_exists() {
    let root = workspace_root();
    let mut missing = Vec::new();
    for (path, text) in text_files() {
        for cited in cited_paths(&text) {
            // Globs and placeholders (`crates/*`, `docs/ablation/...`) are not paths.
            if cited.contains('*') || cited.contains("NNN") {
                continue;
            }
            if !root.join(&cited).exists() {
                missing.push(format!("{}: {cited}", relative(&path)));
            }
        }
    }
    assert!(missing.is_empty(), "files cite repository paths that do not exist:\n{}", missing.join("\n"));
}

#[test]
fn cited_paths_are_found_where_they_start_a_word() {
    let text = "see docs/TRAINING.md, crates/cli/src/main.rs. Not target/docs/x.md or my_docs/a.md.";
    assert_eq!(cited_paths(text), vec!["docs/TRAINING.md", "crates/cli/src/main.rs"]);
}

/// The layers of docs/ARCHITECTURE.md, bottom first.
const LAYERS: [&[&str]; 6] = [
    &["radiate-io", "lidar-bev", "coco-eval", "ptx-build"],
    &["radiate-synth", "prepare", "render"],
    &["tensor-ops"],
    &["rpn-obb", "fusion-net"],
    &["detector", "trainer"],
    &["cli"],
];

/// The `[dependencies]` of a crate's Cargo.toml (dev-dependencies are free to use anything).
fn dependencies(manifest: &str) -> Vec<String> {
    let mut in_deps = false;
    let mut deps = Vec::new();
    for line in manifest.lines() {
        let line = line.trim();
        if line.starts_with('[') {
            in_deps = line == "[dependencies]";
        } else if in_deps
            && !line.is_empty()
            && !line.starts_with('#')
            && let Some(name) = line.split(['.', '=', ' ']).next()
        {
            deps.push(name.to_string());
        }
    }
    deps
}

#[test]
fn dependencies_run_down_the_layers_and_the_bottom_has_no_candle() {
    let root = workspace_root();
    let layer_of = |name: &str| LAYERS.iter().position(|l| l.contains(&name));
    let mut problems = Vec::new();
    let crates: Vec<PathBuf> =
        std::fs::read_dir(root.join("crates")).unwrap().map(|e| e.unwrap().path()).filter(|p| p.is_dir()).collect();
    for dir in crates {
        let name = dir.file_name().unwrap().to_string_lossy().into_owned();
        let Some(layer) = layer_of(&name) else {
            problems.push(format!("crates/{name} is in no layer of docs/ARCHITECTURE.md (update LAYERS here too)"));
            continue;
        };
        let manifest = std::fs::read_to_string(dir.join("Cargo.toml")).unwrap();
        for dep in dependencies(&manifest) {
            if let Some(dep_layer) = layer_of(&dep) {
                // Crates of one layer stand alone, except that the trainer trains the detector.
                let allowed = dep_layer < layer || (name == "trainer" && dep == "detector");
                if !allowed {
                    problems.push(format!("{name} (layer {layer}) depends on {dep} (layer {dep_layer})"));
                }
            }
            if layer < 2 && dep.starts_with("candle") {
                problems.push(format!("{name} is below the model layers but depends on {dep}"));
            }
        }
    }
    let xtask = std::fs::read_to_string(root.join("xtask/Cargo.toml")).unwrap();
    for dep in dependencies(&xtask) {
        if layer_of(&dep).is_some() {
            problems.push(format!("xtask depends on the internal crate {dep}"));
        }
    }
    assert!(problems.is_empty(), "{}", problems.join("\n"));
}
