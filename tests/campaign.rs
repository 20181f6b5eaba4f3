//! `rig campaign`: a small matrix through the real process set, checked
//! against `rig test` of the same stops written independently here; the
//! exit code of a campaign whose criterion must fail; shards merged into the
//! same report as one run; a baseline regression; runs in one session each
//! equal to a separate `rig test`, bit for bit; a campaign stopped by
//! Ctrl-C.

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};

mod common;

use common::{rig_command, rig_test_to_end, summary_json, workspace_root};

const ABS_STOP: &str = "config/scenarios/abs-stop.toml";

fn text(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).into_owned()
}

/// `rig campaign ARGS... --out OUT` from the workspace root, to its end;
/// its output and pid.
fn campaign(args: &[&str], out: &Path) -> (Output, u32) {
    let child = rig_command()
        .arg("campaign")
        .args(args)
        .arg("--out")
        .arg(out)
        .env("RUST_LOG", "warn")
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("rig campaign starts");
    let pid = child.id();
    (child.wait_with_output().expect("rig campaign runs"), pid)
}

/// `rig campaign` with plain arguments (no `--out` added).
fn campaign_plain(args: &[&str]) -> Output {
    rig_command()
        .arg("campaign")
        .args(args)
        .env("RUST_LOG", "warn")
        .stdin(Stdio::null())
        .output()
        .expect("rig campaign runs")
}

fn write_campaign(dir: &Path, body: &str) -> PathBuf {
    let root = workspace_root();
    let path = dir.join("campaign.in.toml");
    let text = format!(
        "scenarios = [\"{root}/{ABS_STOP}\"]\nconfig = \"{root}/config/rig.toml\"\nprocesses = \"{root}/config/sets/offline.toml\"\n{body}",
        root = root.display()
    );
    std::fs::write(&path, text).expect("campaign written");
    path
}

fn results(dir: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(dir.join("results.json")).expect("results.json written");
    serde_json::from_str(&text).expect("results.json is JSON")
}

/// `/dev/shm` entries of the campaign's runs (prefix `rc<pid>x`).
fn campaign_leftovers(pid: u32) -> Vec<String> {
    let prefix = format!("rc{pid}x");
    std::fs::read_dir("/dev/shm")
        .map(|entries| {
            entries
                .flatten()
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .filter(|n| n.starts_with(&prefix))
                .collect()
        })
        .unwrap_or_default()
}

#[test]
fn a_campaign_through_the_set_gives_the_stops_of_individual_rig_tests_of_the_same_scenarios() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("campaign");
    let file = write_campaign(
        dir.path(),
        r#"name = "small"
[set]
max_duration_s = 6.0
[[axis]]
key = "controller"
values = ["rule_based", "slip_regulator"]
[[axis]]
key = "surface"
values = ["dry", "wet"]
[[axis]]
key = "initial_speed_kmh"
values = [60, 100]
[criteria]
no_lock_above_cutoff = true
no_trip = true
"#,
    );
    let (output, pid) = campaign(&[file.to_str().expect("utf-8"), "--jobs", "2"], &out);
    let stderr = text(&output.stderr);
    assert_eq!(
        output.status.code(),
        Some(0),
        "{stderr}\n{}",
        text(&output.stdout)
    );
    assert!(
        campaign_leftovers(pid).is_empty(),
        "left in /dev/shm: {:?}",
        campaign_leftovers(pid)
    );
    for index in 0..8 {
        let root = Path::new(rig_campaign::sessions::IPC_ROOTS).join(format!("rc{pid}x{index}"));
        assert!(
            !root.exists(),
            "run {index}'s iceoryx2 root is left: {}",
            root.display()
        );
    }
    let results = results(&out);
    let runs = results["runs"].as_array().expect("runs");
    assert_eq!(runs.len(), 8, "2 controllers x 2 surfaces x 2 speeds");
    let csv = std::fs::read_to_string(out.join("results.csv")).expect("results.csv");
    assert_eq!(csv.lines().count(), 9, "a header and a row per run:\n{csv}");
    assert!(out.join("report.html").is_file());

    // Each stop again as a plain `rig test` of abs-stop.toml, its controller,
    // surface and speed edited into the shipped file's text here.
    let shipped = std::fs::read_to_string(workspace_root().join(ABS_STOP)).expect("abs-stop");
    for run in runs {
        let (controller, surface) = (
            run["params"]["controller"].as_str().expect("controller"),
            run["params"]["surface"].as_str().expect("surface"),
        );
        let speed = run["params"]["initial_speed_kmh"].as_str().expect("speed");
        let scenario = shipped
            .replace(
                "controller = \"rule_based\"",
                &format!("controller = \"{controller}\""),
            )
            .replace("surface = \"dry\"", &format!("surface = \"{surface}\""))
            .replace(
                "initial_speed_kmh = 100.0",
                &format!("initial_speed_kmh = {speed}.0"),
            )
            .replace("max_duration_s = 8.0", "max_duration_s = 6.0");
        let alone = dir.path().join(format!("alone-{}", run["index"]));
        std::fs::create_dir_all(&alone).expect("dir");
        let path = alone.join("scenario.toml");
        std::fs::write(&path, scenario).expect("scenario");
        let output = rig_test_to_end(&path, &alone, "camp", &[]);
        assert_eq!(output.status.code(), Some(0), "{}", text(&output.stderr));
        let summary = summary_json(&alone);
        let id = run["id"].as_str().expect("id");
        assert_eq!(
            run["metrics"]["stopping_distance_m"], summary["stopping_distance_m"],
            "{id}: the campaign's stop and rig test's, bit for bit"
        );
        assert_eq!(
            run["metrics"]["max_slip_above_cutoff"], summary["max_slip_above_cutoff"],
            "{id}"
        );
        assert_eq!(
            run["controller"].as_str(),
            summary["controller"].as_str(),
            "{id}"
        );
        assert_eq!(run["surface"].as_str(), summary["surface"].as_str(), "{id}");
        assert_eq!(run["status"], "pass", "{id}: {}", run["failed"]);
        let row = csv
            .lines()
            .find(|l| l.split(',').nth(1) == Some(id))
            .expect("the run's row");
        let distance = summary["stopping_distance_m"].as_f64().expect("stop");
        assert!(
            row.split(',')
                .any(|cell| cell.parse::<f64>().ok() == Some(distance)),
            "{id}: the CSV row holds {distance} m: {row}"
        );
    }
}

#[test]
fn a_campaign_with_a_criterion_no_stop_can_meet_exits_1_and_names_the_criterion() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("campaign");
    // No real stop is as short as the ideal one.
    let file = write_campaign(
        dir.path(),
        r#"name = "must-fail"
runner = "in_process"
[[axis]]
key = "controller"
values = ["rule_based", "locked_wheel"]
[criteria]
max_distance_pct_of_ideal = 100.0
no_lock_above_cutoff = true
"#,
    );
    let (output, _) = campaign(&[file.to_str().expect("utf-8")], &out);
    let stdout = text(&output.stdout);
    assert_eq!(
        output.status.code(),
        Some(1),
        "{stdout}{}",
        text(&output.stderr)
    );
    let results = results(&out);
    let runs = results["runs"].as_array().expect("runs");
    for run in runs {
        assert_eq!(run["status"], "fail", "{run}");
        let failed: Vec<&str> = run["failed"]
            .as_array()
            .expect("failed")
            .iter()
            .filter_map(|f| f.as_str())
            .collect();
        assert!(
            failed
                .iter()
                .any(|f| f.starts_with("max_distance_pct_of_ideal: ")),
            "{failed:?}"
        );
    }
    // The locked wheel also fails the lock criterion, and says so.
    let locked = runs
        .iter()
        .find(|r| r["controller"] == "locked_wheel")
        .expect("locked wheel run");
    assert!(
        locked["failed"]
            .to_string()
            .contains("no_lock_above_cutoff"),
        "{locked}"
    );
    assert!(stdout.contains("FAIL"), "{stdout}");
    let html = std::fs::read_to_string(out.join("report.html")).expect("report");
    assert!(
        html.contains("max_distance_pct_of_ideal"),
        "the report names the criterion"
    );
}

#[test]
fn shards_run_apart_and_reported_together_give_the_report_of_one_local_campaign() {
    let dir = tempfile::tempdir().expect("tempdir");
    let file = write_campaign(
        dir.path(),
        r#"name = "shards"
runner = "in_process"
[[axis]]
key = "controller"
values = ["rule_based", "slip_regulator"]
[[axis]]
key = "initial_speed_kmh"
values = [50, 80, 110]
[criteria]
no_lock_above_cutoff = true
"#,
    );
    let file = file.to_str().expect("utf-8");
    let local = dir.path().join("local");
    let (output, _) = campaign(&[file], &local);
    assert_eq!(output.status.code(), Some(0), "{}", text(&output.stderr));

    let sharded = dir.path().join("sharded");
    let sharded_s = sharded.to_str().expect("utf-8");
    let plan = campaign_plain(&["plan", file, "--out", sharded_s]);
    assert_eq!(plan.status.code(), Some(0), "{}", text(&plan.stderr));
    // Before any shard ran, every run is `not_run` and the report fails.
    let early = campaign_plain(&["report", sharded_s]);
    assert_eq!(early.status.code(), Some(1), "{}", text(&early.stderr));
    assert!(
        results(&sharded)["runs"]
            .as_array()
            .expect("runs")
            .iter()
            .all(|r| r["status"] == "not_run")
    );
    for shard in ["1/3", "2/3", "3/3"] {
        let run = campaign_plain(&["run", sharded_s, "--shard", shard]);
        assert_eq!(
            run.status.code(),
            Some(0),
            "shard {shard}: {}",
            text(&run.stderr)
        );
    }
    let report = campaign_plain(&["report", sharded_s]);
    assert_eq!(report.status.code(), Some(0), "{}", text(&report.stderr));
    let html = |d: &Path| std::fs::read(d.join("report.html")).expect("report.html");
    assert!(
        html(&local) == html(&sharded),
        "the sharded report differs from the local one"
    );
    let runs = |d: &Path| results(d)["runs"].clone();
    let strip = |mut v: serde_json::Value| {
        for r in v.as_array_mut().expect("runs") {
            r["wall_s"] = serde_json::Value::Null;
        }
        v
    };
    assert_eq!(strip(runs(&local)), strip(runs(&sharded)));
}

#[test]
fn a_stop_longer_than_the_baselines_by_more_than_the_tolerance_is_a_regression_and_exits_1() {
    let dir = tempfile::tempdir().expect("tempdir");
    let file = write_campaign(
        dir.path(),
        r#"name = "baseline"
runner = "in_process"
[[axis]]
key = "initial_speed_kmh"
values = [60, 100]
[baseline]
tolerance_pct = 2.0
"#,
    );
    let file = file.to_str().expect("utf-8");
    let first = dir.path().join("first");
    let (output, _) = campaign(&[file], &first);
    assert_eq!(output.status.code(), Some(0), "{}", text(&output.stderr));
    // The baseline's 100 km/h stop made 5 % shorter than this code's: this
    // code is then 1/0.95 - 1 = 5.3 % longer, beyond 2 %; the 60 km/h one
    // 1 % shorter: 1.01 % longer, within.
    let mut baseline = results(&first);
    for run in baseline["runs"].as_array_mut().expect("runs") {
        let factor = if run["params"]["initial_speed_kmh"] == "100" {
            0.95
        } else {
            0.99
        };
        let d = run["metrics"]["stopping_distance_m"]
            .as_f64()
            .expect("stop");
        run["metrics"]["stopping_distance_m"] = serde_json::json!(d * factor);
    }
    let baseline_path = dir.path().join("baseline.json");
    std::fs::write(&baseline_path, baseline.to_string()).expect("baseline");
    let second = dir.path().join("second");
    let (output, _) = campaign(
        &[file, "--baseline", baseline_path.to_str().expect("utf-8")],
        &second,
    );
    let stdout = text(&output.stdout);
    assert_eq!(
        output.status.code(),
        Some(1),
        "{stdout}{}",
        text(&output.stderr)
    );
    let results = results(&second);
    let rows = results["baseline"]["rows"]
        .as_array()
        .expect("baseline rows");
    let regressed: Vec<&str> = rows
        .iter()
        .filter(|r| r["regression"] == true)
        .map(|r| r["id"].as_str().expect("id"))
        .collect();
    assert_eq!(regressed.len(), 1, "{rows:?}");
    assert!(regressed[0].contains("100kmh"), "{regressed:?}");
    assert!(stdout.contains("REGRESSION"), "{stdout}");
    let csv = std::fs::read_to_string(second.join("results.csv")).expect("csv");
    assert!(
        csv.lines()
            .next()
            .expect("header")
            .contains("baseline_diff_pct")
    );
}

#[test]
fn a_campaign_file_with_an_unknown_key_is_refused_with_exit_2_naming_it() {
    let dir = tempfile::tempdir().expect("tempdir");
    let file = write_campaign(dir.path(), "name = \"bad\"\n[criteria]\nno_lok = true\n");
    let out = dir.path().join("out");
    let (output, _) = campaign(&[file.to_str().expect("utf-8")], &out);
    let stderr = text(&output.stderr);
    assert_eq!(output.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("no_lok"), "{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
}

#[test]
fn a_run_that_cannot_start_is_an_error_with_its_reason_and_the_campaign_runs_the_rest() {
    let dir = tempfile::tempdir().expect("tempdir");
    let offline = std::fs::read_to_string(workspace_root().join("config/sets/offline.toml"))
        .expect("offline set");
    let broken = dir.path().join("broken-set.toml");
    std::fs::write(
        &broken,
        offline.replace("binary = \"rig-emulator\"", "binary = \"rig-emulatr\""),
    )
    .expect("set");
    // Two runs: the set's processes come from the file, so both error; the
    // second still runs after the first failed.
    let file = write_campaign(
        dir.path(),
        r#"name = "broken"
[[axis]]
key = "initial_speed_kmh"
values = [60, 100]
"#,
    );
    let out = dir.path().join("out");
    let (output, _) = campaign(
        &[
            file.to_str().expect("utf-8"),
            "--processes",
            broken.to_str().expect("utf-8"),
        ],
        &out,
    );
    let stdout = text(&output.stdout);
    assert_eq!(
        output.status.code(),
        Some(1),
        "{stdout}{}",
        text(&output.stderr)
    );
    let results = results(&out);
    let runs = results["runs"].as_array().expect("runs");
    assert_eq!(runs.len(), 2);
    for run in runs {
        assert_eq!(run["status"], "error", "{run}");
        let error = run["error"].as_str().expect("the reason");
        // Refused before the start: `rig test`'s exit code for it.
        assert!(
            error.starts_with("exit 2: ") && error.contains("rig-emulatr"),
            "{error}"
        );
    }
    assert!(stdout.contains("ERROR"), "{stdout}");
}

#[test]
fn a_campaigns_runs_in_one_session_each_equal_a_separate_rig_test_of_their_scenario_bit_for_bit() {
    const LOCKED_WHEEL: &str = "config/scenarios/locked-wheel.toml";
    let root = workspace_root();
    let dir = tempfile::tempdir().expect("tempdir");
    // abs-stop twice in a row in one session (the second from the corner
    // the first left, unless the worker resets it), then another scenario,
    // then abs-stop again after it.
    let order = [ABS_STOP, ABS_STOP, LOCKED_WHEEL, ABS_STOP];
    let scenarios: Vec<String> = order
        .iter()
        .map(|s| format!("\"{}/{s}\"", root.display()))
        .collect();
    let file = dir.path().join("session.toml");
    std::fs::write(
        &file,
        format!(
            "name = \"one-session\"\nscenarios = [{}]\nconfig = \"{root}/config/rig.toml\"\nprocesses = \"{root}/config/sets/offline.toml\"\n",
            scenarios.join(", "),
            root = root.display()
        ),
    )
    .expect("campaign written");
    let out = dir.path().join("campaign");
    let (output, pid) = campaign(&[file.to_str().expect("utf-8"), "--jobs", "1"], &out);
    assert_eq!(
        output.status.code(),
        Some(0),
        "{}{}",
        text(&output.stdout),
        text(&output.stderr)
    );
    assert!(
        campaign_leftovers(pid).is_empty(),
        "left in /dev/shm: {:?}",
        campaign_leftovers(pid)
    );
    // One worker, one session: its runs went one after another in it.
    let sessions: Vec<_> = std::fs::read_dir(out.join("sessions"))
        .expect("the sessions' directory")
        .flatten()
        .collect();
    assert_eq!(sessions.len(), 1, "{sessions:?}");

    let references = dir.path().join("alone");
    for (scenario, tag) in [(ABS_STOP, "cs-abs"), (LOCKED_WHEEL, "cs-lw")] {
        let output = rig_test_to_end(&root.join(scenario), &references.join(tag), tag, &[]);
        assert_eq!(output.status.code(), Some(0), "{}", text(&output.stderr));
    }
    let results = results(&out);
    let runs = results["runs"].as_array().expect("runs");
    assert_eq!(runs.len(), order.len());
    let mut distances = Vec::new();
    for (run, scenario) in runs.iter().zip(order) {
        let run_dir = out.join(run["dir"].as_str().expect("dir"));
        let reference = references.join(if scenario == ABS_STOP {
            "cs-abs"
        } else {
            "cs-lw"
        });
        let (code, report) = rig_testkit::compare_runs(&reference, &run_dir);
        assert_eq!(
            code,
            0,
            "{} = rig test {scenario}:\n{report}",
            run_dir.display()
        );
        assert!(
            report.contains("rigstack/sensor: ") && !report.contains("rigstack/sensor: 0 "),
            "the frames compared: {report}"
        );
        assert!(
            report.contains("physics keys, 0 differ"),
            "the summaries compared: {report}"
        );
        // The campaign's metrics are the run's summary's.
        let summary = summary_json(&run_dir);
        assert_eq!(
            run["metrics"]["stopping_distance_m"],
            summary["stopping_distance_m"]
        );
        assert!(run_dir.join("plot.png").is_file(), "{}", run_dir.display());
        assert!(
            run_dir.join("supervisor.log").is_file(),
            "{}",
            run_dir.display()
        );
        distances.push(summary["stopping_distance_m"].as_f64());
    }
    // The scenarios differ where they should (so equality tells runs apart).
    assert_ne!(distances[0], distances[2]);
}

/// Processes whose command line names one of the campaign's prefixes.
fn campaign_processes(pid: u32) -> Vec<String> {
    let prefix = format!("rc{pid}x");
    std::fs::read_dir("/proc")
        .map(|entries| {
            entries
                .flatten()
                .filter(|e| e.file_name().to_string_lossy().parse::<u32>().is_ok())
                .filter_map(|e| std::fs::read(e.path().join("cmdline")).ok())
                .map(|c| String::from_utf8_lossy(&c).replace('\0', " "))
                .filter(|c| c.contains(&prefix))
                .collect()
        })
        .unwrap_or_default()
}

#[test]
fn a_campaign_stopped_by_ctrl_c_stops_its_runs_leaves_nothing_and_rates_only_the_runs_made() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("campaign");
    // Snow stops from high speeds: long runs, so that the signal finds one
    // going however fast the machine.
    let file = write_campaign(
        dir.path(),
        r#"name = "stopped"
[set]
surface = "snow"
max_duration_s = 30.0
[[axis]]
key = "initial_speed_kmh"
values = [130, 125, 120, 115, 110, 105]
"#,
    );
    let child = rig_command()
        .arg("campaign")
        .arg(&file)
        .args(["--jobs", "2", "--out"])
        .arg(&out)
        .env("RUST_LOG", "warn")
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("rig campaign starts");
    let pid = child.id();
    // Once a run is over the worker that made it has begun its next.
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(600);
    let one_done = || {
        std::fs::read_dir(out.join("runs"))
            .map(|runs| {
                runs.flatten()
                    .any(|r| r.path().join("result.json").is_file())
            })
            .unwrap_or(false)
    };
    while !one_done() {
        assert!(
            std::time::Instant::now() < deadline,
            "no run ended in 600 s"
        );
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    let kill = Command::new("kill")
        .args(["-INT", &pid.to_string()])
        .status()
        .expect("kill runs");
    assert!(kill.success());
    let output = child.wait_with_output().expect("rig campaign ends");
    let stdout = text(&output.stdout);
    assert_eq!(
        output.status.code(),
        Some(1),
        "{stdout}{}",
        text(&output.stderr)
    );
    assert!(
        campaign_leftovers(pid).is_empty(),
        "left in /dev/shm: {:?}",
        campaign_leftovers(pid)
    );
    assert!(
        campaign_processes(pid).is_empty(),
        "left running: {:?}",
        campaign_processes(pid)
    );
    let results = results(&out);
    let runs = results["runs"].as_array().expect("runs");
    assert_eq!(runs.len(), 6);
    let made = runs.iter().filter(|r| r["status"] != "not_run").count();
    assert!((1..6).contains(&made), "{made} made: {runs:?}");
    let stopped: Vec<&serde_json::Value> = runs
        .iter()
        .filter(|r| r["failed"].to_string().contains("stopped by SIGINT"))
        .collect();
    assert!(!stopped.is_empty(), "a run going was stopped: {runs:?}");
    assert!(stopped.iter().all(|r| r["status"] == "not_run"));
    assert!(
        stdout.contains(&format!("runs/min ({made} of 6 runs made)")),
        "the rate counts the {made} runs made: {stdout}"
    );
}
