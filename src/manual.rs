//! `rig completions SHELL` and `rig man --out DIR`, generated from the
//! command line itself ([`crate::cli::command`]) when asked, so neither can
//! go stale and nothing is generated into the source tree.

use std::path::{Path, PathBuf};

use anyhow::Context;
use clap_mangen::roff::{Roff, bold, roman};

use crate::cli::{self, Exit};

/// The completion script for `shell`.
pub fn completions(shell: clap_complete::Shell) -> Vec<u8> {
    let mut cmd = cli::command();
    let mut script = Vec::new();
    clap_complete::generate(shell, &mut cmd, "rig", &mut script);
    script
}

/// Writes one man page per command into `dir` (made if missing), named as
/// man(1) finds them: `rig.1`, `rig-test.1`, `rig-ctl-status.1`, ...
/// Returns the pages written.
pub fn write_man_pages(dir: &Path) -> anyhow::Result<Vec<PathBuf>> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let mut cmd = cli::command().disable_help_subcommand(true);
    // Gives every subcommand its full name (`rig-ctl-status`).
    cmd.build();
    let mut written = Vec::new();
    write_pages(&cmd, "", dir, &mut written)?;
    Ok(written)
}

fn write_pages(
    cmd: &clap::Command,
    path: &str,
    dir: &Path,
    written: &mut Vec<PathBuf>,
) -> anyhow::Result<()> {
    let (name, page) = man_page(cmd, path)?;
    let file = dir.join(format!("{name}.1"));
    std::fs::write(&file, page).with_context(|| format!("writing {}", file.display()))?;
    written.push(file);
    for sub in cmd.get_subcommands().filter(|s| !s.is_hide_set()) {
        write_pages(
            sub,
            &cli::subcommand_path(path, sub.get_name()),
            dir,
            written,
        )?;
    }
    Ok(())
}

/// A command's page name (`rig-ctl-status`) and its roff text: clap_mangen's
/// sections, with the exit codes as man-pages(7)'s EXIT STATUS section
/// (before VERSION) instead of its untitled after-help text.
fn man_page(cmd: &clap::Command, path: &str) -> anyhow::Result<(String, String)> {
    let name = cmd
        .get_display_name()
        .unwrap_or_else(|| cmd.get_name())
        .to_owned();
    // An empty date would vanish from the .TH line and shift the fields
    // after it; a blank one is quoted.
    let date = match env!("RIG_REVISION_DATE") {
        "" => " ",
        date => date,
    };
    let man = clap_mangen::Man::new(cmd.clone().after_help(None::<&'static str>))
        .title(name.to_uppercase())
        .date(date)
        .source(format!("rigstack {}", env!("CARGO_PKG_VERSION")))
        .manual("rigstack");
    let mut page = Vec::new();
    man.render(&mut page)
        .with_context(|| format!("rendering {name}.1"))?;
    let mut page = String::from_utf8(page).context("a man page that is not UTF-8")?;
    if let Some(table) = cli::exit_codes(path) {
        let section = exit_status(table);
        match page.find("\n.SH VERSION\n") {
            Some(at) => page.insert_str(at + 1, &section),
            None => page.push_str(&section),
        }
    }
    Ok((name, page))
}

/// `.SH "EXIT STATUS"` with a tagged paragraph per code.
fn exit_status(table: &[Exit]) -> String {
    let mut roff = Roff::new();
    roff.control("SH", ["EXIT STATUS"]);
    for exit in table {
        roff.control("TP", []);
        roff.text([bold(exit.code.to_string())]);
        roff.text([roman(exit.meaning)]);
    }
    // Without the preamble every render starts with: the page has it.
    let preamble = Roff::new().render();
    let text = roff.render();
    text.strip_prefix(&preamble).unwrap_or(&text).to_owned()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_page_has_its_exit_status_before_its_version() {
        let mut cmd = cli::command().disable_help_subcommand(true);
        cmd.build();
        let test = cmd
            .get_subcommands()
            .find(|s| s.get_name() == "test")
            .expect("rig test");
        let (name, page) = man_page(test, "test").expect("renders");
        assert_eq!(name, "rig-test");
        assert!(page.contains("\n.TH RIG-TEST 1 "), "{page}");
        // Five fields: the manual's name is the last.
        let th = page.lines().find(|l| l.starts_with(".TH ")).expect(".TH");
        let source = format!(" \"rigstack {}\" rigstack", env!("CARGO_PKG_VERSION"));
        assert!(th.ends_with(&source), "{th}");
        let status = page.find("\n.SH \"EXIT STATUS\"\n").expect("EXIT STATUS");
        let version = page.find("\n.SH VERSION\n").expect("VERSION");
        assert!(status < version, "{page}");
        assert!(page.contains(".TP\n\\fB5\\fR\n"), "{page}");
        // The after-help text is not there twice.
        assert!(!page.contains("Exit status:"), "{page}");
        assert_eq!(page.matches(".ie \\n(.g").count(), 1, "{page}");
    }
}
