//! `rig --version`: the package's version and the git revision `rig` was
//! built from, e.g. `0.1.0 (b2a136f)`, `0.1.0 (b2a136f, dirty)`, or
//! `0.1.0 (no git revision)` outside a git checkout (a source tarball).
//! Nothing here fails the build: without git the revision is unknown.
//!
//! Only the root package has this script, so a commit reruns it and
//! rebuilds this package's targets, never the libraries.
//!
//! "dirty": tracked files of the sources `rig` and the binaries it starts
//! are built from differ from HEAD, staged or not. The sources: the root
//! package's [`ROOT_SOURCES`] and the directory of every other crate (each
//! tracked Cargo.toml's). Cargo reruns the script when one of them changes
//! and when HEAD or the branch it names moves, so the flag is never stale;
//! edits elsewhere (the README, config/, tests/, scripts) leave it clean.

use std::path::{Path, PathBuf};
use std::process::Command;

/// What the root package builds from, relative to the workspace root (its
/// tests/ are not in a binary).
const ROOT_SOURCES: &[&str] = &["build.rs", "Cargo.toml", "Cargo.lock", "src"];

fn main() {
    let root = PathBuf::from(std::env::var_os("CARGO_MANIFEST_DIR").unwrap_or_default());
    let revision = revision(&root);
    for path in &revision.watch {
        println!("cargo:rerun-if-changed={}", path.display());
    }
    println!(
        "cargo:rustc-env=RIG_VERSION={} ({})",
        std::env::var("CARGO_PKG_VERSION").unwrap_or_default(),
        revision.text
    );
    // The man pages' date.
    println!(
        "cargo:rustc-env=RIG_REVISION_DATE={}",
        revision.date.unwrap_or_default()
    );
}

/// What `--version` says of the revision, and the files whose change makes
/// it stale.
#[derive(Debug)]
pub struct Revision {
    /// `b2a136f`, `b2a136f, dirty` or `no git revision`.
    pub text: String,
    /// The revision's commit date, YYYY-MM-DD.
    pub date: Option<String>,
    pub watch: Vec<PathBuf>,
}

/// The revision of the checkout at `root`; never fails.
pub fn revision(root: &Path) -> Revision {
    // build.rs itself at least: with no rerun-if-changed at all, cargo
    // would rerun the script on any change in the package (the workspace).
    let mut watch = vec![root.join("build.rs")];
    // A tarball unpacked inside another repository (a home directory under
    // git) is no checkout of rigstack: that repository's HEAD is not ours.
    let ours = git(root, &["rev-parse", "--show-toplevel"])
        .and_then(|top| Path::new(&top).canonicalize().ok())
        .is_some_and(|top| root.canonicalize().is_ok_and(|root| root == top));
    let short = ours
        .then(|| git(root, &["rev-parse", "--short", "HEAD"]))
        .flatten();
    let Some(short) = short else {
        return Revision {
            text: "no git revision".to_owned(),
            date: None,
            watch,
        };
    };
    // In a worktree `.git` is a file; git names the files of this one.
    // HEAD's reflog moves with every commit, also on a branch whose ref is
    // only in packed-refs (a new loose ref is a file nobody watched). Not
    // the index: git rewrites it on a mere `git status`, and an edit it
    // records is an edit of a watched source already.
    let mut git_files = vec![
        "HEAD".to_owned(),
        "logs/HEAD".to_owned(),
        "packed-refs".to_owned(),
    ];
    if let Some(branch) = git(root, &["symbolic-ref", "-q", "HEAD"]) {
        git_files.push(branch);
    }
    for name in git_files {
        if let Some(path) = git(root, &["rev-parse", "--git-path", &name]) {
            // A path that does not exist would rerun the script every build.
            let path = root.join(path);
            if path.exists() {
                watch.push(path);
            }
        }
    }
    let sources = sources(root);
    for path in sources.iter().map(|s| root.join(s)) {
        if path.exists() && !watch.contains(&path) {
            watch.push(path);
        }
    }
    // --no-optional-locks: no index refresh written from inside a build.
    let mut status = vec![
        "--no-optional-locks",
        "status",
        "--porcelain",
        "--untracked-files=no",
        "--",
    ];
    status.extend(sources.iter().map(String::as_str));
    let text = match git(root, &status) {
        Some(changes) if changes.is_empty() => short,
        Some(_) => format!("{short}, dirty"),
        // The revision is known; whether the sources match it is not.
        None => format!("{short}, unknown whether dirty"),
    };
    let date = git(root, &["log", "-1", "--format=%cs", "HEAD"]);
    Revision { text, date, watch }
}

/// The root package's sources and every other crate's directory, relative
/// to `root`.
fn sources(root: &Path) -> Vec<String> {
    let mut sources: Vec<String> = ROOT_SOURCES.iter().map(|s| (*s).to_owned()).collect();
    let manifests = git(root, &["ls-files", "--", ":(glob)**/Cargo.toml"]).unwrap_or_default();
    sources.extend(
        manifests
            .lines()
            .filter_map(|manifest| manifest.strip_suffix("/Cargo.toml"))
            .map(str::to_owned),
    );
    sources
}

/// `git ARGS` in `dir`: its trimmed stdout, or None when git is missing
/// or fails.
fn git(dir: &Path, args: &[&str]) -> Option<String> {
    let output = Command::new("git")
        .arg("-C")
        .arg(dir)
        .args(args)
        .output()
        .ok()?;
    if !output.status.success() {
        return None;
    }
    String::from_utf8(output.stdout)
        .ok()
        .map(|s| s.trim().to_owned())
}
