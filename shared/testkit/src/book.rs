//! mdBook and its link checker, for the book in `docs/` (`tests/docs.rs`),
//! built into `target/` as [`crate::iox2_bin_dir`] builds `iox2`.

use std::path::PathBuf;
use std::process::Command;
use std::sync::OnceLock;

use crate::{lock, profile_dir, run};

/// The crates the book is built and checked with, and their versions:
/// `mdbook`, and `mdbook-linkcheck2`, the renderer of the book's
/// `[output.linkcheck2]`.
pub const BOOK_TOOLS: [(&str, &str); 2] = [("mdbook", "0.5.4"), ("mdbook-linkcheck2", "0.13.0")];

/// The directory with `mdbook` and `mdbook-linkcheck2` (mdbook finds the
/// checker on `PATH`): `target/mdbook/bin`, installed with `cargo install
/// --locked --debug` on first use (cargo needs the registry then), reused
/// while its stamp names the versions of [`BOOK_TOOLS`]. Panics, saying
/// why, when they cannot be installed.
pub fn book_bin_dir() -> PathBuf {
    static INSTALLED: OnceLock<Result<PathBuf, String>> = OnceLock::new();
    match INSTALLED.get_or_init(install_book_tools) {
        Ok(path) => path.clone(),
        Err(e) => panic!("mdBook and its link checker in target/mdbook: {e}"),
    }
}

fn install_book_tools() -> Result<PathBuf, String> {
    let root = profile_dir()
        .parent()
        .ok_or("no target directory")?
        .join("mdbook");
    let bin = root.join("bin");
    let stamp = root.join("installed-versions");
    let wanted: String = BOOK_TOOLS
        .iter()
        .map(|(krate, version)| format!("{krate} {version}\n"))
        .collect();
    // Test binaries may run at the same time: one installs, the others wait
    // on the lock and then find the tools installed.
    let _lock = lock(&root.with_extension("lock"))?;
    if BOOK_TOOLS
        .iter()
        .all(|(krate, _)| bin.join(krate).is_file())
        && std::fs::read_to_string(&stamp).is_ok_and(|s| s == wanted)
    {
        return Ok(bin);
    }
    let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
    for (krate, version) in BOOK_TOOLS {
        // A debug build (less CPU than a release one; the book is small),
        // without debuginfo: with it the two binaries take 250 MB.
        run(Command::new(&cargo)
            .env("CARGO_PROFILE_DEV_DEBUG", "false")
            .args(["install", krate, "--locked", "--debug", "--force"])
            .args(["--version", version])
            .arg("--root")
            .arg(&root))?;
    }
    std::fs::write(&stamp, wanted).map_err(|e| format!("{}: {e}", stamp.display()))?;
    Ok(bin)
}
