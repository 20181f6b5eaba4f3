//! `rig`'s command-line conventions, on the real binary: shell completions,
//! man pages, `--version` with the git revision, the control socket from
//! either position or `RIG_CTL_SOCKET`, and the exit codes in `--help`.
//! None of them starts a process set.

use std::io::ErrorKind;
use std::os::unix::net::UnixListener;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::Duration;

// The version logic, tested on repositories made here (the real build
// can only be seen in the one checkout it was built in).
#[allow(dead_code)]
#[path = "../build.rs"]
mod build_script;

/// The commands, as a user types them.
const COMMANDS: &[&str] = &[
    "test",
    "up",
    "ctl",
    "doctor",
    "campaign",
    "replay",
    "completions",
    "man",
];

/// Every man page `rig man` is to write: one per command and subcommand.
const PAGES: &[&str] = &[
    "rig",
    "rig-test",
    "rig-recover",
    "rig-up",
    "rig-ctl",
    "rig-ctl-status",
    "rig-ctl-swap-abs",
    "rig-ctl-reset",
    "rig-ctl-stop",
    "rig-ctl-run",
    "rig-ctl-runs",
    "rig-ctl-down",
    "rig-ctl-iox2-config",
    "rig-doctor",
    "rig-campaign",
    "rig-campaign-plan",
    "rig-campaign-run",
    "rig-campaign-report",
    "rig-replay",
    "rig-completions",
    "rig-man",
];

/// The words that call the command of man page `page`: `rig-ctl-swap-abs`
/// → `ctl swap-abs`.
fn command_words(page: &str) -> Vec<String> {
    let words: Vec<&str> = page.split('-').skip(1).collect();
    match words.as_slice() {
        [parent, "swap", "abs"] => vec![(*parent).to_owned(), "swap-abs".to_owned()],
        [parent, "iox2", "config"] => vec![(*parent).to_owned(), "iox2-config".to_owned()],
        other => other.iter().map(|w| (*w).to_owned()).collect(),
    }
}

fn workspace_root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// `rig` in the workspace root, its own environment's socket variable
/// removed.
fn rig() -> Command {
    let mut command = Command::new(env!("CARGO_BIN_EXE_rig"));
    command
        .current_dir(workspace_root())
        .env_remove("RIG_CTL_SOCKET")
        .env_remove("CARGO")
        .stdin(Stdio::null());
    command
}

fn run(command: &mut Command) -> (Output, String, String) {
    let output = command.output().expect("rig runs");
    let stdout = String::from_utf8_lossy(&output.stdout).into_owned();
    let stderr = String::from_utf8_lossy(&output.stderr).into_owned();
    (output, stdout, stderr)
}

fn completions(shell: &str) -> String {
    let (output, stdout, stderr) = run(rig().args(["completions", shell]));
    assert_eq!(output.status.code(), Some(0), "{stderr}");
    stdout
}

/// What bash completes after `words` (the last one being typed), with the
/// script sourced.
fn bash_completes(script: &Path, words: &[&str]) -> Vec<String> {
    let quoted: Vec<String> = words.iter().map(|w| format!("'{w}'")).collect();
    let program = format!(
        "source '{}' && complete -p rig && COMP_WORDS=({}) && COMP_CWORD={} && \
         _rig rig '{}' '{}' && printf '%s\\n' \"${{COMPREPLY[@]}}\"",
        script.display(),
        quoted.join(" "),
        words.len() - 1,
        words[words.len() - 1],
        words[words.len().saturating_sub(2)],
    );
    let output = Command::new("bash")
        .args(["--norc", "-c", &program])
        .output()
        .expect("bash runs (Essential on Debian)");
    let stdout = String::from_utf8_lossy(&output.stdout).into_owned();
    assert!(
        output.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let mut lines = stdout.lines();
    let registered = lines.next().unwrap_or_default();
    assert!(
        registered.starts_with("complete ") && registered.ends_with(" rig"),
        "`complete -p rig` says {registered:?}"
    );
    lines.map(str::to_owned).collect()
}

#[test]
fn the_bash_completion_script_is_valid_bash_that_completes_rigs_commands_and_subcommands() {
    let dir = tempfile::tempdir().expect("tempdir");
    let script = dir.path().join("rig.bash");
    std::fs::write(&script, completions("bash")).expect("writes the script");
    let syntax = Command::new("bash")
        .arg("-n")
        .arg(&script)
        .output()
        .expect("bash runs");
    assert!(
        syntax.status.success(),
        "bash -n: {}",
        String::from_utf8_lossy(&syntax.stderr)
    );
    let commands = bash_completes(&script, &["rig", ""]);
    for command in COMMANDS {
        assert!(
            commands.iter().any(|c| c == command),
            "`rig <TAB>` does not offer {command}: {commands:?}"
        );
    }
    let mut ctl = bash_completes(&script, &["rig", "ctl", "st"]);
    ctl.sort();
    assert_eq!(ctl, ["status", "stop"], "`rig ctl st<TAB>`");
    let test_options = bash_completes(&script, &["rig", "test", "--cl"]);
    assert_eq!(test_options, ["--clock"], "`rig test --cl<TAB>`");
}

#[test]
fn the_zsh_and_fish_completion_scripts_name_every_command() {
    let zsh = completions("zsh");
    assert!(zsh.starts_with("#compdef rig\n"), "{zsh}");
    let fish = completions("fish");
    for command in COMMANDS {
        assert!(zsh.contains(&format!("'{command}:")), "zsh lacks {command}");
        assert!(
            fish.contains(&format!(
                "complete -c rig -n \"__fish_rig_needs_command\" -f -a \"{command}\""
            )),
            "fish lacks {command}"
        );
    }
    assert!(zsh.contains("'swap-abs:"), "zsh lacks rig ctl swap-abs");
    assert!(
        fish.contains("-a \"swap-abs\""),
        "fish lacks rig ctl swap-abs"
    );
}

#[test]
fn rig_man_writes_a_roff_page_for_every_command_and_subcommand_with_its_exit_status() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("man1");
    let (output, _, stderr) = run(rig().arg("man").arg("--out").arg(&out));
    assert_eq!(output.status.code(), Some(0), "{stderr}");
    let mut written: Vec<String> = std::fs::read_dir(&out)
        .expect("the directory is made")
        .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
        .collect();
    written.sort();
    let mut expected: Vec<String> = PAGES.iter().map(|p| format!("{p}.1")).collect();
    expected.sort();
    assert_eq!(written, expected);
    for page in PAGES {
        let text = std::fs::read_to_string(out.join(format!("{page}.1"))).expect("reads");
        let lines: Vec<&str> = text.lines().collect();
        let th = lines
            .iter()
            .find(|l| l.starts_with(".TH "))
            .unwrap_or_else(|| panic!("{page}.1 has no .TH line:\n{text}"));
        assert!(
            th.starts_with(&format!(".TH {} 1 ", page.to_uppercase())),
            "{page}.1: {th}"
        );
        // NAME: "rig\-ctl\-status \- what it does", as whatis(1) reads it.
        let name = lines
            .iter()
            .position(|l| *l == ".SH NAME")
            .unwrap_or_else(|| panic!("{page}.1 has no NAME section"));
        let roff_name = page.replace('-', "\\-");
        assert!(
            lines[name + 1].starts_with(&format!("{roff_name} \\- ")),
            "{page}.1 NAME: {}",
            lines[name + 1]
        );
        let mut words = vec!["rig".to_owned()];
        words.extend(command_words(page));
        let synopsis = format!("\\fB{}\\fR", words.join(" ").replace('-', "\\-"));
        assert!(
            text.contains(&format!(".SH SYNOPSIS\n{synopsis}")),
            "{page}.1 SYNOPSIS lacks {synopsis}:\n{text}"
        );
        assert!(
            text.contains(".SH \"EXIT STATUS\"\n.TP\n\\fB0\\fR\n"),
            "{page}.1 has no exit status:\n{text}"
        );
    }
}

/// Git's answer in the workspace, or None outside a checkout.
fn git(args: &[&str]) -> Option<String> {
    let output = Command::new("git")
        .arg("-C")
        .arg(workspace_root())
        .args(args)
        .output()
        .ok()?;
    output
        .status
        .success()
        .then(|| String::from_utf8_lossy(&output.stdout).trim().to_owned())
}

/// What `rig` and its set's binaries are built from, by cargo's account:
/// every workspace member's directory, the root package's own sources (its
/// tests/ excepted) and the lock file.
fn workspace_sources() -> Vec<String> {
    let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
    let output = Command::new(cargo)
        .args([
            "metadata",
            "--no-deps",
            "--format-version",
            "1",
            "--offline",
        ])
        .current_dir(workspace_root())
        .output()
        .expect("cargo metadata runs");
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let metadata: serde_json::Value = serde_json::from_slice(&output.stdout).expect("JSON");
    let root = workspace_root().canonicalize().expect("the root");
    let mut sources: Vec<String> = ["build.rs", "Cargo.toml", "Cargo.lock", "src"]
        .map(str::to_owned)
        .into();
    for package in metadata["packages"].as_array().expect("packages") {
        let manifest = Path::new(package["manifest_path"].as_str().expect("a path"));
        let dir = manifest.parent().expect("a directory");
        let relative = dir.strip_prefix(&root).expect("in the workspace");
        if !relative.as_os_str().is_empty() {
            sources.push(relative.to_str().expect("utf-8").to_owned());
        }
    }
    assert!(sources.len() > 20, "{sources:?}");
    sources
}

#[test]
fn rig_version_names_the_revision_git_gives_and_whether_its_sources_differ_from_it() {
    let (output, stdout, stderr) = run(rig().arg("--version"));
    assert_eq!(output.status.code(), Some(0), "{stderr}");
    let version = env!("CARGO_PKG_VERSION");
    let expected = match git(&["rev-parse", "--short", "HEAD"]) {
        // A source tarball.
        None => format!("rig {version} (no git revision)\n"),
        Some(short) => {
            let mut status = vec![
                "--no-optional-locks".to_owned(),
                "status".to_owned(),
                "--porcelain".to_owned(),
                "--untracked-files=no".to_owned(),
                "--".to_owned(),
            ];
            status.extend(workspace_sources());
            let status: Vec<&str> = status.iter().map(String::as_str).collect();
            if git(&status).expect("git status").is_empty() {
                format!("rig {version} ({short})\n")
            } else {
                format!("rig {version} ({short}, dirty)\n")
            }
        }
    };
    assert_eq!(stdout, expected);
    // Every command says the same.
    let (_, ctl, _) = run(rig().args(["ctl", "--version"]));
    assert_eq!(ctl, expected.replacen("rig ", "rig-ctl ", 1));
}

/// `git ARGS` in `dir`, which must succeed; its stdout.
fn git_in(dir: &Path, args: &[&str]) -> String {
    // Without the user's configuration (a signing key, hooks, a default
    // branch), so that the commits here are made the same everywhere.
    let output = Command::new("git")
        .env("GIT_CONFIG_GLOBAL", "/dev/null")
        .env("GIT_CONFIG_NOSYSTEM", "1")
        .arg("-C")
        .arg(dir)
        .args(["-c", "user.name=rig test", "-c", "user.email=rig@test"])
        .args(args)
        .output()
        .expect("git runs: the tests need git (apt-get install git)");
    assert!(
        output.status.success(),
        "git {args:?}: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    String::from_utf8_lossy(&output.stdout).trim().to_owned()
}

/// A repository at `dir` with one commit of a workspace's files: the root
/// package, a crate in shared/x, a script in tools/.
fn package_repo(dir: &Path) {
    for sub in ["src", "shared/x/src", "tools"] {
        std::fs::create_dir_all(dir.join(sub)).expect("mkdir");
    }
    for (file, text) in [
        ("src/main.rs", "fn main() {}\n"),
        ("build.rs", "fn main() {}\n"),
        ("Cargo.toml", "[package]\n"),
        ("README.md", "read me\n"),
        ("shared/x/Cargo.toml", "[package]\n"),
        ("shared/x/src/lib.rs", "\n"),
        ("tools/script.py", "print()\n"),
    ] {
        std::fs::write(dir.join(file), text).expect("writes");
    }
    git_in(dir, &["init", "-q", "-b", "main"]);
    git_in(dir, &["add", "."]);
    git_in(dir, &["commit", "-q", "-m", "one"]);
}

#[test]
fn outside_a_git_checkout_the_version_says_there_is_no_revision() {
    let dir = tempfile::tempdir().expect("tempdir");
    std::fs::write(dir.path().join("build.rs"), "fn main() {}\n").expect("writes");
    let revision = build_script::revision(dir.path());
    assert_eq!(revision.text, "no git revision");
    assert_eq!(revision.watch, [dir.path().join("build.rs")]);
    // A tarball unpacked inside someone's repository is not that checkout.
    let outer = tempfile::tempdir().expect("tempdir");
    package_repo(outer.path());
    let unpacked = outer.path().join("rigstack-0.1.0");
    std::fs::create_dir(&unpacked).expect("mkdir");
    assert_eq!(build_script::revision(&unpacked).text, "no git revision");
}

#[test]
fn a_checkout_is_dirty_when_its_sources_change_staged_or_not_and_not_for_other_files() {
    let dir = tempfile::tempdir().expect("tempdir");
    let repo = dir.path();
    package_repo(repo);
    let short = git_in(repo, &["rev-parse", "--short", "HEAD"]);
    let dirty = format!("{short}, dirty");
    let text = || build_script::revision(repo).text;
    assert_eq!(text(), short);
    std::fs::write(repo.join("README.md"), "read me again\n").expect("writes");
    std::fs::write(repo.join("tools/script.py"), "print(1)\n").expect("writes");
    std::fs::write(repo.join("notes.txt"), "untracked\n").expect("writes");
    assert_eq!(text(), short, "no source changed");
    std::fs::write(repo.join("shared/x/src/lib.rs"), "// changed\n").expect("writes");
    assert_eq!(text(), dirty, "a crate's source changed");
    git_in(repo, &["checkout", "--", "shared/x/src/lib.rs"]);
    assert_eq!(text(), short);
    std::fs::write(repo.join("src/main.rs"), "fn main() { todo!() }\n").expect("writes");
    assert_eq!(text(), dirty, "the root package's source changed");
    git_in(repo, &["add", "src/main.rs"]);
    assert_eq!(text(), dirty, "staged");
    git_in(repo, &["commit", "-q", "-m", "two"]);
    let next = git_in(repo, &["rev-parse", "--short", "HEAD"]);
    assert_ne!(next, short);
    assert_eq!(text(), next);
}

#[test]
fn in_a_worktree_the_version_watches_that_worktrees_head_its_branch_and_the_sources() {
    let dir = tempfile::tempdir().expect("tempdir");
    let main = dir.path().join("main");
    package_repo(&main);
    let tree = dir.path().join("tree");
    git_in(
        &main,
        &[
            "worktree",
            "add",
            "-q",
            "-b",
            "side",
            tree.to_str().expect("utf-8"),
        ],
    );
    assert!(tree.join(".git").is_file(), "a worktree's .git is a file");
    let revision = build_script::revision(&tree);
    assert_eq!(
        revision.text,
        git_in(&tree, &["rev-parse", "--short", "HEAD"])
    );
    let git_dir = main.join(".git").canonicalize().expect("the git dir");
    let watched: Vec<PathBuf> = revision
        .watch
        .iter()
        .map(|p| p.canonicalize().expect("a watched file exists"))
        .collect();
    for file in [
        git_dir.join("worktrees/tree/HEAD"),
        git_dir.join("worktrees/tree/logs/HEAD"),
        git_dir.join("refs/heads/side"),
        tree.join("src").canonicalize().expect("src"),
        tree.join("shared/x").canonicalize().expect("shared/x"),
    ] {
        assert!(
            watched.contains(&file),
            "{} not watched: {watched:?}",
            file.display()
        );
    }
    // Not the main checkout's HEAD: its commits are not this tree's. Nor
    // the scripts, nor the index (a `git status` rewrites it).
    for file in [
        git_dir.join("HEAD"),
        git_dir.join("worktrees/tree/index"),
        tree.join("tools").canonicalize().expect("tools"),
    ] {
        assert!(!watched.contains(&file), "{} watched", file.display());
    }
}

/// Starts `rig ctl ARGS` with `env`, waits until it connects to `listener`,
/// then hangs up without answering: rig must say so, naming the socket.
fn ctl_reaches(listener: &UnixListener, socket: &Path, args: &[&str], env: Option<&Path>) {
    listener.set_nonblocking(true).expect("non-blocking");
    let mut command = rig();
    command
        .arg("ctl")
        .args(args)
        .stdout(Stdio::null())
        .stderr(Stdio::piped());
    if let Some(path) = env {
        command.env("RIG_CTL_SOCKET", path);
    }
    let mut child = command.spawn().expect("rig starts");
    loop {
        match listener.accept() {
            Ok((connection, _)) => {
                drop(connection);
                break;
            }
            Err(e) if e.kind() == ErrorKind::WouldBlock => {
                if let Some(status) = child.try_wait().expect("waits") {
                    let output = child.wait_with_output().expect("output");
                    panic!(
                        "`rig ctl {args:?}` (RIG_CTL_SOCKET {env:?}) never connected to {}: {status}, {}",
                        socket.display(),
                        String::from_utf8_lossy(&output.stderr)
                    );
                }
                std::thread::sleep(Duration::from_millis(10));
            }
            Err(e) => panic!("accept: {e}"),
        }
    }
    let output = child.wait_with_output().expect("rig ends");
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains(&format!(
            "the supervisor on {} closed the connection without answering",
            socket.display()
        )),
        "{stderr}"
    );
}

#[test]
fn rig_ctl_reaches_the_socket_given_before_or_after_the_subcommand_or_in_rig_ctl_socket() {
    let dir = tempfile::tempdir().expect("tempdir");
    let socket = |name: &str| dir.path().join(name);
    let (before, after, env) = (
        socket("before.sock"),
        socket("after.sock"),
        socket("env.sock"),
    );
    let listen = |path: &Path| UnixListener::bind(path).expect("binds");
    let (l_before, l_after, l_env) = (listen(&before), listen(&after), listen(&env));
    let text = |p: &Path| p.to_str().expect("utf-8").to_owned();
    ctl_reaches(
        &l_before,
        &before,
        &["--socket", &text(&before), "status"],
        None,
    );
    ctl_reaches(
        &l_after,
        &after,
        &["status", "--socket", &text(&after)],
        None,
    );
    ctl_reaches(&l_env, &env, &["status"], Some(&env));
    // The command line wins over the variable, in either position.
    let elsewhere = socket("not-listening.sock");
    ctl_reaches(
        &l_after,
        &after,
        &["runs", "--socket", &text(&after)],
        Some(&elsewhere),
    );
    ctl_reaches(
        &l_before,
        &before,
        &["--socket", &text(&before), "down"],
        Some(&elsewhere),
    );
}

#[test]
fn a_socket_nobody_listens_on_is_named_in_the_error_from_each_way_of_giving_it() {
    let dir = tempfile::tempdir().expect("tempdir");
    let missing = dir.path().join("missing.sock");
    let path = missing.to_str().expect("utf-8");
    let ways: [(&[&str], bool); 3] = [
        (&["--socket", path, "status"], false),
        (&["status", "--socket", path], false),
        (&["status"], true),
    ];
    for (args, by_env) in ways {
        let mut command = rig();
        command.arg("ctl").args(args);
        if by_env {
            command.env("RIG_CTL_SOCKET", &missing);
        }
        let (output, _, stderr) = run(&mut command);
        assert_eq!(output.status.code(), Some(2), "{args:?}: {stderr}");
        // That path and no longer one.
        let named = stderr
            .strip_prefix(&format!("error: no supervisor listening on {path}"))
            .and_then(|rest| rest.chars().next())
            .is_some_and(|next| !next.is_alphanumeric() && !matches!(next, '/' | '.' | '-' | '_'));
        assert!(named, "{args:?}: {stderr}");
    }
}

/// The exit codes a `--help` lists under "Exit status:".
fn help_exit_codes(help: &str) -> Vec<u8> {
    help.split_once("Exit status:\n")
        .unwrap_or_else(|| panic!("no exit status in\n{help}"))
        .1
        .lines()
        .filter_map(|line| line.strip_prefix("  "))
        .filter_map(|rest| rest.split_whitespace().next()?.parse().ok())
        .collect()
}

/// `rig test`'s exit codes as the book lists them (docs/src/running-tests.md,
/// "Exit codes": items `- N: ...`).
fn book_exit_codes() -> Vec<u8> {
    let path = workspace_root().join("docs/src/running-tests.md");
    let book = std::fs::read_to_string(&path).expect("the book's running-tests chapter");
    let (_, list) = book
        .split_once("## Exit codes\n\n`test_outcome` in the summary says the same:\n\n")
        .expect("the book lists rig test's exit codes");
    list.lines()
        .take_while(|line| line.starts_with("- ") || line.starts_with("  "))
        .filter_map(|line| line.strip_prefix("- "))
        .map(|item| {
            let (code, _) = item.split_once(':').expect("`- N: meaning`");
            code.parse().expect("a code")
        })
        .collect()
}

#[test]
fn rig_test_help_lists_every_exit_code_the_book_lists_and_no_other() {
    let mut readme = book_exit_codes();
    readme.sort_unstable();
    assert_eq!(readme.len(), 5, "{readme:?}");
    for flag in ["--help", "-h"] {
        let (output, stdout, stderr) = run(rig().args(["test", flag]));
        assert_eq!(output.status.code(), Some(0), "{stderr}");
        let mut help = help_exit_codes(&stdout);
        help.sort_unstable();
        assert_eq!(help, readme, "rig test {flag}:\n{stdout}");
    }
}

#[test]
fn every_command_lists_its_exit_codes_in_its_help() {
    for page in PAGES {
        let args = command_words(page);
        let (output, stdout, stderr) = run(rig().args(&args).arg("--help"));
        assert_eq!(output.status.code(), Some(0), "{args:?}: {stderr}");
        let codes = help_exit_codes(&stdout);
        assert!(codes.contains(&0), "rig {args:?} --help: {codes:?}");
        assert!(
            codes.contains(&2),
            "bad input, rig {args:?} --help: {codes:?}"
        );
    }
}
