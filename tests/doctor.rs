//! `rig doctor` (the real binary) and the session's systemd unit
//! (issue 14, items 8 and 10). No test here judges this host: the verdicts
//! depend on the machine (a VM fails the latency baseline), so the tests
//! check that every check is there with a verdict, a value and, when it is
//! not a pass, what to change, and that the exit code follows the verdict.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use rig_testkit::workspace_root;
use serde_json::Value;

/// The emulation period of config/rig.toml (`emulation.rate_hz = 1000`), µs.
const PERIOD_US: f64 = 1000.0;

/// The freshly built `rig`.
fn rig() -> PathBuf {
    rig_testkit::binary("rig")
}

/// `rig doctor ARGS` in the workspace root (its default set and config).
fn doctor(args: &[&str]) -> Output {
    Command::new(rig())
        .current_dir(workspace_root())
        .arg("doctor")
        .args(args)
        .output()
        .expect("rig doctor runs")
}

fn json_report(output: &Output) -> Value {
    let text = String::from_utf8_lossy(&output.stdout);
    serde_json::from_str(&text).unwrap_or_else(|e| {
        panic!(
            "rig doctor --json prints JSON ({e}):\n{text}\nstderr:\n{}",
            String::from_utf8_lossy(&output.stderr)
        )
    })
}

fn verdict_rank(verdict: &str) -> u8 {
    match verdict {
        "pass" => 0,
        "warn" => 1,
        "fail" => 2,
        other => panic!("{other:?} is no verdict"),
    }
}

/// Every check has a name, a value and a verdict, and a fix exactly when
/// it is not a pass; the report's verdict is the worst, and the exit code
/// follows it (0 pass or warn, 1 fail). Returns the check names.
fn assert_checks_well_formed(report: &Value, output: &Output) -> Vec<String> {
    let checks = report["checks"].as_array().expect("checks is a list");
    let mut worst = 0;
    let mut names = Vec::new();
    for check in checks {
        let name = check["name"].as_str().expect("a check has a name");
        let value = check["value"].as_str().expect("a check has a value");
        assert!(!value.is_empty(), "{name}: empty value");
        let verdict = check["verdict"].as_str().expect("a check has a verdict");
        let rank = verdict_rank(verdict);
        worst = worst.max(rank);
        match (rank, check["fix"].as_str()) {
            (0, None) => {}
            (0, Some(fix)) => panic!("{name} passes but says to change: {fix}"),
            (_, Some(fix)) => assert!(!fix.is_empty(), "{name}: empty fix"),
            (_, None) => panic!("{name} is {verdict} without saying what to change"),
        }
        names.push(name.to_owned());
    }
    let verdict = report["verdict"].as_str().expect("a report verdict");
    assert_eq!(verdict_rank(verdict), worst, "the worst check decides");
    let expected_code = if verdict == "fail" { 1 } else { 0 };
    assert_eq!(
        output.status.code(),
        Some(expected_code),
        "exit code of a {verdict} report; stderr:\n{}",
        String::from_utf8_lossy(&output.stderr)
    );
    names
}

#[test]
fn rig_doctor_json_reports_every_check_with_a_verdict_and_a_thousand_wake_ups_per_cpu_in_one_second()
 {
    let output = doctor(&["--latency-s", "1", "--json"]);
    let report = json_report(&output);
    let names = assert_checks_well_formed(&report, &output);

    let cpus: Vec<u64> = report["cpus"]
        .as_array()
        .expect("cpus is a list")
        .iter()
        .map(|c| c.as_u64().expect("a CPU number"))
        .collect();
    assert!(!cpus.is_empty(), "no CPU checked");
    for name in [
        "kernel.preemption",
        "rt_throttling",
        "cpu_isolation",
        "limits.rtprio",
        "limits.memlock",
    ] {
        assert!(names.iter().any(|n| n == name), "no {name} in {names:?}");
    }
    for cpu in &cpus {
        for name in [
            format!("governor.cpu{cpu}"),
            format!("timer_latency.cpu{cpu}"),
        ] {
            assert!(names.contains(&name), "no {name} in {names:?}");
        }
    }

    let latency = report["latency"].as_array().expect("a latency baseline");
    assert_eq!(latency.len(), cpus.len(), "one baseline per CPU");
    let mut worst_max_us: f64 = 0.0;
    for (entry, cpu) in latency.iter().zip(&cpus) {
        assert_eq!(entry["cpu"].as_u64(), Some(*cpu));
        assert_eq!(entry["planned_wakeups"].as_u64(), Some(1000), "{entry}");
        let scheduling = entry["scheduling"].as_str().expect("scheduling named");
        assert!(scheduling.starts_with("SCHED_"), "{scheduling}");
        let figures = &entry["figures"];
        let count = figures["count"].as_u64().expect("a count");
        assert!((900..=1000).contains(&count), "CPU {cpu}: {count} wake-ups");
        let value = |key: &str| figures[key].as_f64().unwrap_or_else(|| panic!("{key}"));
        let (p50, p99, p999, max) = (
            value("p50_us"),
            value("p99_us"),
            value("p99_9_us"),
            value("max_us"),
        );
        assert!(
            0.0 <= p50 && p50 <= p99 && p99 <= p999 && p999 <= max,
            "CPU {cpu}: percentiles out of order: {figures}"
        );
        let buckets = entry["histogram"].as_array().expect("a histogram");
        let in_buckets: u64 = buckets
            .iter()
            .map(|b| b["count"].as_u64().expect("a bucket count"))
            .sum();
        assert_eq!(in_buckets, count, "CPU {cpu}: every wake-up in a bucket");
        worst_max_us = worst_max_us.max(max);
    }

    let deadline = &report["deadline"];
    assert_eq!(deadline["period_us"].as_f64(), Some(PERIOD_US));
    assert_eq!(deadline["fail_at_us"].as_f64(), Some(PERIOD_US));
    assert_eq!(deadline["warn_at_us"].as_f64(), Some(PERIOD_US / 2.0));
    assert_eq!(deadline["worst_max_us"].as_f64(), Some(worst_max_us));
    let fraction = deadline["worst_fraction"].as_f64().expect("a fraction");
    assert!(
        (fraction - worst_max_us / PERIOD_US).abs() < 1e-9,
        "{deadline}"
    );
    let expected = if worst_max_us >= PERIOD_US {
        "fail"
    } else if worst_max_us >= PERIOD_US / 2.0 {
        "warn"
    } else {
        "pass"
    };
    assert_eq!(deadline["verdict"].as_str(), Some(expected), "{deadline}");
}

#[test]
fn rig_doctor_checks_the_cpus_given_and_skips_the_baseline_at_zero_seconds() {
    let output = doctor(&["--cpus", "0", "--latency-s", "0", "--json"]);
    let report = json_report(&output);
    let names = assert_checks_well_formed(&report, &output);

    assert_eq!(report["cpus"], serde_json::json!([0]));
    assert_eq!(report["cpus_source"], "--cpus");
    assert!(
        report["latency"].is_null(),
        "no baseline: {}",
        report["latency"]
    );
    assert!(report["deadline"]["verdict"].is_null());
    assert!(names.contains(&"governor.cpu0".to_owned()), "{names:?}");
    assert!(
        !names.iter().any(|n| n.starts_with("timer_latency")
            || (n.starts_with("governor.") && n != "governor.cpu0")),
        "only CPU 0, no baseline: {names:?}"
    );
}

#[test]
fn rig_doctor_prints_a_table_with_each_check_what_to_change_and_the_verdict() {
    let json = json_report(&doctor(&["--cpus", "0", "--latency-s", "0", "--json"]));
    let output = doctor(&["--cpus", "0", "--latency-s", "0"]);
    let table = String::from_utf8_lossy(&output.stdout);

    for check in json["checks"].as_array().expect("checks") {
        let name = check["name"].as_str().expect("name");
        let verdict = check["verdict"].as_str().expect("verdict");
        let row = table
            .lines()
            .find(|line| line.split_whitespace().next() == Some(name))
            .unwrap_or_else(|| panic!("no row for {name}:\n{table}"));
        assert_eq!(row.split_whitespace().nth(1), Some(verdict), "{row}");
        if let Some(fix) = check["fix"].as_str() {
            assert!(
                table.contains(&format!("-> {fix}")),
                "{name}'s fix:\n{table}"
            );
        }
    }
    let verdict = json["verdict"].as_str().expect("verdict").to_uppercase();
    assert!(
        table.lines().any(|l| l == format!("verdict: {verdict}")),
        "{table}"
    );
    assert!(table.contains("deadline: no latency baseline"), "{table}");
}

#[test]
fn rig_doctor_refuses_a_process_set_it_cannot_read_with_exit_2_naming_it() {
    let output = doctor(&["--processes", "config/sets/no-such-set.toml"]);
    assert_eq!(output.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(stderr.contains("config/sets/no-such-set.toml"), "{stderr}");
    assert!(output.stdout.is_empty(), "no report printed");
}

/// The unit as shipped, with its binary (`/opt/rigstack/bin/rig`) and
/// working directory (`/opt/rigstack`) moved to this build and this
/// checkout: `systemd-analyze verify` refuses a unit whose ExecStart is not
/// an executable, and would see only the path, not whether it is a `rig`.
fn unit_for_this_build(dir: &Path) -> PathBuf {
    let shipped = workspace_root().join("config/systemd/rigstack.service");
    let text = std::fs::read_to_string(&shipped).expect("the unit is in config/systemd");
    for line in [
        "Type=notify",
        "NotifyAccess=main",
        "User=rig",
        "RuntimeDirectoryMode=0700",
        "LimitRTPRIO=99",
        "LimitMEMLOCK=infinity",
        "WorkingDirectory=/opt/rigstack",
    ] {
        assert!(
            text.lines().any(|l| l == line),
            "the unit has no line {line:?}"
        );
    }
    assert!(
        text.contains("ExecStart=/opt/rigstack/bin/rig up --processes config/sets/rig.toml"),
        "the unit runs a session"
    );
    let rig = rig();
    let local = text
        .replace("/opt/rigstack/bin/rig", &rig.display().to_string())
        .replace(
            "WorkingDirectory=/opt/rigstack",
            &format!("WorkingDirectory={}", workspace_root().display()),
        );
    assert!(!local.contains("/opt/rigstack"), "every path moved");
    let path = dir.join("rigstack.service");
    std::fs::write(&path, local).expect("unit written");
    path
}

#[test]
fn the_session_unit_passes_systemd_analyze_verify_with_its_binary_in_place() {
    let dir = tempfile::tempdir().expect("temp dir");
    let unit = unit_for_this_build(dir.path());

    let output = Command::new(rig_testkit::debian_program("systemd-analyze", &["systemd"]))
        .arg("verify")
        .arg(&unit)
        .output()
        .expect("systemd-analyze runs");

    // verify exits 0 on unknown keys and bad values too, and only warns:
    // any line about the unit is a finding.
    let said = format!(
        "{}{}",
        String::from_utf8_lossy(&output.stdout),
        String::from_utf8_lossy(&output.stderr)
    );
    assert!(output.status.success(), "systemd-analyze verify:\n{said}");
    let findings: Vec<&str> = said
        .lines()
        .filter(|l| l.contains("rigstack.service"))
        .collect();
    assert!(findings.is_empty(), "systemd-analyze verify:\n{said}");
}

/// A realtime `rig test` of the rig's set run where real time is not
/// granted (RLIMIT_RTPRIO and RLIMIT_MEMLOCK low, and neither CAP_SYS_NICE
/// nor CAP_IPC_LOCK, dropped from the bounding set even for root) is a
/// host unfit for the set: refused before anything starts, exit 2, as
/// `rig up` refuses it, and the refusal names what to change.
#[test]
fn a_rig_test_where_real_time_is_not_granted_is_refused_with_exit_2_naming_the_limits_to_raise() {
    let out_dir = tempfile::tempdir().expect("tempdir");
    let output = Command::new("prlimit")
        .args(["--rtprio=0:0", "--memlock=65536:65536", "--"])
        .args([
            "setpriv",
            "--bounding-set=-sys_nice,-ipc_lock",
            "--inh-caps=-sys_nice,-ipc_lock",
            "--",
        ])
        .arg(rig())
        .current_dir(workspace_root())
        .args([
            "test",
            "config/scenarios/abs-stop.toml",
            "--processes",
            "config/sets/rig.toml",
            "--clock",
            "realtime",
            "--ipc-prefix",
            "doctor_unfit_",
            "--out",
        ])
        .arg(out_dir.path())
        .output()
        .expect("prlimit and setpriv run (util-linux)");
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(2), "{stderr}");
    for what in [
        "limits.rtprio",
        "LimitRTPRIO",
        "limits.memlock",
        "LimitMEMLOCK",
    ] {
        assert!(stderr.contains(what), "names {what}: {stderr}");
    }
    let summary: Value = serde_json::from_str(
        &std::fs::read_to_string(out_dir.path().join("summary.json")).expect("summary.json"),
    )
    .expect("JSON");
    assert_eq!(summary["exit_code"], 2, "{summary}");
    assert!(
        summary["processes"]
            .as_object()
            .is_some_and(|p| p.is_empty()),
        "nothing started: {summary}"
    );
}
