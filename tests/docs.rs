//! The book in `docs/` and the README: the book builds with mdBook and its
//! link checker, every link of the book and of the README names a file and
//! heading that exist (into the repository's files too), the README begins
//! with its two commands, the fault table names real tests, and the rig
//! PC's install command installs every binary the rig's process sets name.

use std::collections::BTreeSet;
use std::path::{Component, Path, PathBuf};
use std::process::Command;

use rig_supervisor::set::ProcessSet;
use rig_testkit::book::book_bin_dir;
use rig_testkit::workspace_root;

/// The chapter with the rig PC's install command.
const INSTALL_CHAPTER: &str = "docs/src/rig-pc.md";
/// The process sets the rig PC runs: the unit's, and the one with the
/// gateway.
const RIG_SETS: [&str; 2] = ["config/sets/rig.toml", "config/sets/rig-gateway.toml"];

#[test]
fn the_book_builds_with_no_broken_link() {
    let bin = book_bin_dir();
    let out = tempfile::tempdir().expect("a temporary directory");
    let path = std::env::join_paths(std::iter::once(bin.clone()).chain(std::env::split_paths(
        &std::env::var_os("PATH").unwrap_or_default(),
    )))
    .expect("PATH joins");
    let build = Command::new(bin.join("mdbook"))
        .arg("build")
        .arg(workspace_root().join("docs"))
        .arg("--dest-dir")
        .arg(out.path())
        .env("PATH", path)
        .output()
        .expect("mdbook runs");
    let log = format!(
        "{}{}",
        String::from_utf8_lossy(&build.stdout),
        String::from_utf8_lossy(&build.stderr)
    );
    assert!(
        build.status.success(),
        "mdbook build docs: {}\n{log}",
        build.status
    );
    // Both renderers ran: the HTML, and the link checker (a book.toml
    // without it would build and check nothing).
    assert!(
        out.path().join("html/index.html").is_file(),
        "no HTML book:\n{log}"
    );
    assert!(
        out.path().join("linkcheck2").is_dir(),
        "the link checker did not run:\n{log}"
    );
}

#[test]
fn every_link_in_the_book_names_a_file_and_heading_that_exist() {
    // The link checker sees files, not anchors (linkcheck2 0.13 does not
    // resolve fragments), so both are checked here, into the repository too.
    let root = workspace_root();
    let mut checked = 0;
    let mut broken = Vec::new();
    for chapter in markdown_files(&root.join("docs/src")) {
        let (n, mut bad) = broken_links(&chapter);
        checked += n;
        broken.append(&mut bad);
    }
    assert!(
        broken.is_empty(),
        "broken links in the book:\n{}",
        broken.join("\n")
    );
    assert!(checked > 50, "only {checked} links found in the book");
}

#[test]
fn every_relative_link_in_the_readme_names_a_file_and_heading_that_exist() {
    let (checked, broken) = broken_links(&workspace_root().join("README.md"));
    assert!(broken.is_empty(), "broken links:\n{}", broken.join("\n"));
    assert!(
        checked > 10,
        "only {checked} relative links found in README.md"
    );
}

#[test]
fn the_readme_begins_with_the_run_command_and_the_test_command() {
    let readme = read(&workspace_root().join("README.md"));
    let mut lines = readme.lines().filter(|l| !l.trim().is_empty());
    assert_eq!(lines.next(), Some("# rigstack"));
    let first: Vec<&str> = lines.take(4).collect();
    assert_eq!(
        first,
        [
            "```sh",
            "cargo run --release -- test config/scenarios/abs-stop.toml",
            "cargo test --workspace --no-fail-fast",
            "```"
        ]
    );
}

#[test]
fn every_test_the_fault_table_names_exists() {
    let root = workspace_root();
    let table = read(&root.join("docs/src/faults.md"));
    let sources: String = rust_files(&root).iter().map(|f| read(f)).collect();
    let mut named = 0;
    let mut missing = Vec::new();
    for row in table.lines().filter(|l| l.starts_with("| ")) {
        let Some(tests) = row.trim_end_matches('|').rsplit('|').next() else {
            continue;
        };
        for span in tests.split('`').skip(1).step_by(2) {
            let name = span.rsplit("::").next().unwrap_or(span);
            // Test names are sentences; paths and crate names are not.
            if name.matches('_').count() < 3 || name.contains('/') {
                continue;
            }
            named += 1;
            if !sources.contains(&format!("fn {name}(")) {
                missing.push(span.to_owned());
            }
        }
    }
    assert!(
        missing.is_empty(),
        "the fault table names tests that do not exist:\n{}",
        missing.join("\n")
    );
    assert!(
        named > 50,
        "only {named} test names found in the fault table"
    );
}

#[test]
fn the_rig_pc_install_command_installs_every_binary_the_rigs_sets_name() {
    let root = workspace_root();
    let chapter = read(&root.join(INSTALL_CHAPTER));
    let command = chapter
        .lines()
        .find(|l| l.contains("sudo cp target/release/{"))
        .unwrap_or_else(|| panic!("no `sudo cp target/release/{{...}}` in {INSTALL_CHAPTER}"));
    let list = command
        .split_once('{')
        .and_then(|(_, rest)| rest.split_once('}'))
        .map(|(list, _)| list)
        .expect("the install command's brace list closes");
    let installed: BTreeSet<&str> = list.split(',').map(str::trim).collect();

    let mut needed = BTreeSet::from(["rig".to_owned(), "rig-plot".to_owned()]);
    for set in RIG_SETS {
        let set = ProcessSet::load(&root.join(set)).unwrap_or_else(|e| panic!("{set}: {e}"));
        needed.extend(set.processes.iter().map(|p| p.binary.clone()));
        needed.extend(set.controllers.values().map(|c| c.binary.clone()));
    }
    let missing: Vec<&String> = needed
        .iter()
        .filter(|b| !installed.contains(b.as_str()))
        .collect();
    assert!(
        missing.is_empty(),
        "{INSTALL_CHAPTER} installs {installed:?}, not {missing:?}"
    );

    // The unit runs one of the sets checked here.
    let unit = read(&root.join("config/systemd/rigstack.service"));
    let unit_set = unit
        .split_once("--processes ")
        .and_then(|(_, rest)| rest.split_whitespace().next())
        .expect("the unit's ExecStart names --processes");
    assert!(
        RIG_SETS.contains(&unit_set),
        "the unit runs {unit_set}, not one of {RIG_SETS:?}"
    );

    // And every name installed is a binary the workspace builds.
    let bins = workspace_binaries();
    let unknown: Vec<&&str> = installed.iter().filter(|b| !bins.contains(**b)).collect();
    assert!(
        unknown.is_empty(),
        "{INSTALL_CHAPTER} installs {unknown:?}, which the workspace does not build"
    );
}

/// The names of every binary target of the workspace's packages.
fn workspace_binaries() -> BTreeSet<String> {
    let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
    let out = Command::new(cargo)
        .args(["metadata", "--no-deps", "--format-version", "1"])
        .current_dir(workspace_root())
        .output()
        .expect("cargo metadata runs");
    assert!(
        out.status.success(),
        "cargo metadata: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let metadata: serde_json::Value =
        serde_json::from_slice(&out.stdout).expect("cargo metadata prints JSON");
    let mut bins = BTreeSet::new();
    for package in metadata["packages"].as_array().into_iter().flatten() {
        for target in package["targets"].as_array().into_iter().flatten() {
            let is_bin = target["kind"]
                .as_array()
                .is_some_and(|k| k.iter().any(|k| k == "bin"));
            if let (true, Some(name)) = (is_bin, target["name"].as_str()) {
                bins.insert(name.to_owned());
            }
        }
    }
    bins
}

/// How many local links `file` has, and those whose file or heading is
/// not there.
fn broken_links(file: &Path) -> (usize, Vec<String>) {
    let root = workspace_root();
    let mut checked = 0;
    let mut broken = Vec::new();
    for link in links(&read(file)) {
        let Some((target, anchor)) = local_target(file, &link) else {
            continue;
        };
        checked += 1;
        let at = relative(&root, file);
        if !target.exists() {
            broken.push(format!("{at}: {link}: no such file"));
        } else if let Some(anchor) = anchor
            && !headings(&read(&target)).contains(&anchor)
        {
            broken.push(format!("{at}: {link}: no heading #{anchor}"));
        }
    }
    (checked, broken)
}

/// The inline links (`[text](target)`) of a Markdown text, outside fenced
/// code blocks and code spans.
fn links(markdown: &str) -> Vec<String> {
    let mut prose = String::new();
    let mut fenced = false;
    for line in markdown.lines() {
        if line.trim_start().starts_with("```") {
            fenced = !fenced;
        } else if !fenced {
            prose.push_str(line);
            prose.push('\n');
        }
    }
    // Code spans may wrap a line: pair the backticks over the whole text.
    let outside_code: String = prose.split('`').step_by(2).collect::<Vec<_>>().join(" ");
    outside_code
        .split("](")
        .skip(1)
        .filter_map(|rest| {
            rest.split_once(')')
                .map(|(target, _)| target.trim().to_owned())
        })
        .collect()
}

/// A link's file (resolved against the linking file's directory, or the
/// linking file itself for `#anchor`) and anchor; `None` for a web link.
fn local_target(from: &Path, link: &str) -> Option<(PathBuf, Option<String>)> {
    if link.contains("://") || link.starts_with("mailto:") {
        return None;
    }
    let (path, anchor) = match link.split_once('#') {
        Some((path, anchor)) => (path, Some(anchor.to_owned())),
        None => (link, None),
    };
    let dir = from.parent().expect("a file has a directory");
    let target = if path.is_empty() {
        from.to_owned()
    } else {
        normalize(&dir.join(path))
    };
    Some((target, anchor))
}

/// `a/b/../c` as `a/c`, without asking the file system.
fn normalize(path: &Path) -> PathBuf {
    let mut out = PathBuf::new();
    for part in path.components() {
        match part {
            Component::ParentDir => {
                out.pop();
            }
            Component::CurDir => {}
            other => out.push(other),
        }
    }
    out
}

/// The anchors of a Markdown file's headings, as mdBook and GitHub make
/// them: lowercase, letters, digits, `-` and `_` kept, spaces as `-`.
fn headings(markdown: &str) -> BTreeSet<String> {
    let mut fenced = false;
    let mut ids = BTreeSet::new();
    for line in markdown.lines() {
        if line.trim_start().starts_with("```") {
            fenced = !fenced;
            continue;
        }
        let Some(title) = line.strip_prefix('#').filter(|_| !fenced) else {
            continue;
        };
        let title = title.trim_start_matches('#').trim();
        ids.insert(
            title
                .chars()
                .filter_map(|c| match c {
                    c if c.is_alphanumeric() || c == '-' || c == '_' => {
                        Some(c.to_ascii_lowercase())
                    }
                    c if c.is_whitespace() => Some('-'),
                    _ => None,
                })
                .collect(),
        );
    }
    ids
}

fn markdown_files(dir: &Path) -> Vec<PathBuf> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "md"))
        .collect();
    files.sort();
    files
}

/// Every `.rs` file of the repository outside `target/`.
fn rust_files(root: &Path) -> Vec<PathBuf> {
    fn walk(dir: &Path, out: &mut Vec<PathBuf>) {
        for entry in std::fs::read_dir(dir).into_iter().flatten().flatten() {
            let path = entry.path();
            let name = entry.file_name();
            if entry.file_type().is_ok_and(|t| t.is_dir()) {
                if name != "target" && name != ".git" && name != "node_modules" {
                    walk(&path, out);
                }
            } else if path.extension().is_some_and(|x| x == "rs") {
                out.push(path);
            }
        }
    }
    let mut out = Vec::new();
    walk(root, &mut out);
    out
}

fn read(path: &Path) -> String {
    std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

fn relative(root: &Path, path: &Path) -> String {
    path.strip_prefix(root)
        .unwrap_or(path)
        .display()
        .to_string()
}
