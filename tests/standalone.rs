//! The repository stands alone: no tracked file names a path outside the repository.
//!
//! A clone must build, test and run with nothing beside it. This test reads every file that git
//! tracks and fails on any relative path (a token starting with `../`) that, resolved from the
//! file's folder, climbs above the repository root, or that names a `shared/…` file the repository
//! does not hold (the folder of task notes beside a developer's clone), and on the environment
//! variable that once pointed the tests at a folder beside the clone. `.ci/run` also runs the whole suite with
//! every folder beside the clone hidden (scripts/without_siblings.sh), so a file read from there
//! fails the run instead of passing by luck.

use std::path::{Path, PathBuf};
use std::process::Command;

fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().expect("tests/ has a parent").to_path_buf()
}

fn tracked_files(root: &Path) -> Vec<PathBuf> {
    let out = Command::new("git")
        .arg("-C")
        .arg(root)
        .args(["ls-files", "-z"])
        .output()
        .expect("git ls-files runs");
    assert!(out.status.success(), "git ls-files failed: {}", String::from_utf8_lossy(&out.stderr));
    out.stdout
        .split(|b| *b == 0)
        .filter(|p| !p.is_empty())
        .map(|p| PathBuf::from(String::from_utf8_lossy(p).into_owned()))
        .collect()
}

/// Every token of `line` that starts with `../` (path characters only).
fn relative_paths(line: &str) -> Vec<&str> {
    let is_path = |c: char| c.is_ascii_alphanumeric() || "._-/".contains(c);
    let mut out = Vec::new();
    let mut rest = line;
    while let Some(at) = rest.find("../") {
        // A `../` inside a longer token (`a/../b`, `.../`) is part of that token, not a start.
        let starts_token = rest[..at].chars().next_back().is_none_or(|c| !is_path(c));
        let tail = &rest[at..];
        let len = tail.find(|c: char| !is_path(c)).unwrap_or(tail.len());
        if starts_token {
            out.push(&tail[..len]);
        }
        rest = &tail[len.max(3)..];
    }
    out
}

/// Resolves `rel` lexically against `dir` (both relative to the root); `None` if it climbs
/// above the root.
fn resolve(dir: &Path, rel: &str) -> Option<PathBuf> {
    let mut parts: Vec<&str> = dir.iter().map(|c| c.to_str().unwrap_or("")).collect();
    for seg in rel.split('/') {
        match seg {
            "" | "." => {}
            ".." => {
                parts.pop()?;
            }
            s => parts.push(s),
        }
    }
    Some(parts.iter().collect())
}

#[test]
fn no_tracked_file_names_a_path_outside_the_repository() {
    let root = repo_root();
    // Spelled in two pieces so that this file does not name it.
    let shared_dir_var = format!("PREFHRL_{}", "SHARED_DIR");
    let mut offences = Vec::new();
    let files = tracked_files(&root);
    assert!(files.len() > 50, "git ls-files listed only {} files", files.len());
    for rel in files {
        // This file's own examples of bad paths are not references.
        if rel == Path::new("tests/standalone.rs") {
            continue;
        }
        let Ok(text) = std::fs::read_to_string(root.join(&rel)) else { continue }; // binary
        let dir = rel.parent().unwrap_or(Path::new("")).to_path_buf();
        for (n, line) in text.lines().enumerate() {
            if line.contains(&shared_dir_var) {
                offences.push(format!("{}:{}: names {shared_dir_var}", rel.display(), n + 1));
            }
            for path in relative_paths(line) {
                let what = match resolve(&dir, path) {
                    None => "climbs above the repository root",
                    Some(p) if p.starts_with("shared") && p.components().count() > 1 && !root.join(&p).exists() => {
                        "names a shared/ file the repository does not hold"
                    }
                    Some(_) => continue,
                };
                offences.push(format!("{}:{}: `{path}` {what}: {}", rel.display(), n + 1, line.trim()));
            }
        }
    }
    assert!(offences.is_empty(), "paths outside the repository:\n{}", offences.join("\n"));
}

#[test]
fn relative_paths_are_found_and_resolved() {
    assert_eq!(relative_paths("see ../../x.md and `../y/z`."), vec!["../../x.md", "../y/z"]);
    assert!(relative_paths("a/../b .../c no path").is_empty());
    assert_eq!(resolve(Path::new("shared/ball"), "../../docs/TASKS.md"), Some(PathBuf::from("docs/TASKS.md")));
    assert_eq!(resolve(Path::new("shared/ball"), "../../../shared/TASKS.md"), None);
    assert_eq!(resolve(Path::new("shared"), "../shared/TASKS.md"), Some(PathBuf::from("shared/TASKS.md")));
}
