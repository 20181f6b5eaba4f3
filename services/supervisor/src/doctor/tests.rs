//! The checks on a fake /proc and /sys, and the verdicts.

use std::path::Path;

use super::host::{Host, Limit, Limits};
use super::latency::{CpuLatency, LatencyFigures, judge};
use super::*;

/// A host tree under a temp dir, written file by file.
struct FakeHost {
    dir: tempfile::TempDir,
}

impl FakeHost {
    /// A plain host: CPUs 0-3 online, none isolated, a PREEMPT_DYNAMIC
    /// kernel, RT throttling at the kernel's default, no cpufreq.
    fn new() -> FakeHost {
        let host = FakeHost {
            dir: tempfile::tempdir().expect("temp dir"),
        };
        host.write("/sys/devices/system/cpu/online", "0-3\n");
        host.write("/sys/devices/system/cpu/isolated", "\n");
        host.write("/proc/sys/kernel/osrelease", "6.1.0-test\n");
        host.write(
            "/proc/sys/kernel/version",
            "#1 SMP PREEMPT_DYNAMIC Debian 6.1\n",
        );
        host.write("/proc/cmdline", "console=ttyS0 quiet\n");
        host.write("/proc/sys/kernel/sched_rt_runtime_us", "950000\n");
        host.write("/proc/sys/kernel/sched_rt_period_us", "1000000\n");
        host.write(
            "/proc/self/status",
            "Name:\trig\nUid:\t1000\t1000\t1000\t1000\nCapEff:\t0000000000000000\n",
        );
        host
    }

    fn write(&self, path: &str, text: &str) {
        let file = self.dir.path().join(path.trim_start_matches('/'));
        std::fs::create_dir_all(file.parent().unwrap_or(Path::new("/"))).expect("dir");
        std::fs::write(file, text).expect("write");
    }

    fn host(&self) -> Host {
        Host::at(self.dir.path())
    }
}

fn check_named<'a>(report: &'a DoctorReport, name: &str) -> &'a Check {
    report
        .checks
        .iter()
        .find(|c| c.name == name)
        .unwrap_or_else(|| panic!("no check {name} in {:#?}", report.checks))
}

/// Limits that cover everything: unlimited.
fn unlimited() -> Limits {
    let none = Limit {
        soft: None,
        hard: None,
    };
    Limits {
        memlock: Ok(none),
        rtprio: Ok(none),
    }
}

fn request(cpus: &[usize]) -> DoctorRequest {
    DoctorRequest {
        cpus: cpus.to_vec(),
        cpus_source: "test".into(),
        period_s: 0.001,
        needs: RealtimeNeeds {
            max_fifo_priority: Some(85),
            mlockall: true,
        },
        latency_s: None,
        latency_fifo_priority: None,
    }
}

#[test]
fn a_preempt_rt_kernel_passes_and_a_preempt_dynamic_one_warns_naming_the_rt_kernel() {
    let fake = FakeHost::new();
    let report = check_on(&request(&[1]), &fake.host(), &unlimited());
    let check = check_named(&report, "kernel.preemption");
    assert_eq!(check.verdict, Verdict::Warn);
    assert!(check.value.contains("PREEMPT_DYNAMIC"), "{check:?}");
    let fix = check.fix.as_deref().expect("a fix");
    assert!(fix.contains("PREEMPT_RT"), "{fix}");
    assert!(fix.contains("preempt=full"), "mode unknown: {fix}");

    fake.write(
        "/proc/sys/kernel/version",
        "#1 SMP PREEMPT_RT Debian 6.1-rt\n",
    );
    let report = check_on(&request(&[1]), &fake.host(), &unlimited());
    assert_eq!(
        check_named(&report, "kernel.preemption").verdict,
        Verdict::Pass
    );
}

#[test]
fn the_dynamic_preemption_mode_is_read_from_debugfs() {
    let fake = FakeHost::new();
    fake.write(
        "/sys/kernel/debug/sched/preempt",
        "none voluntary (full) lazy\n",
    );
    let check = host::preemption(&fake.host());
    assert!(check.value.contains("mode full"), "{check:?}");
    assert!(
        !check.fix.as_deref().unwrap_or("").contains("preempt=full"),
        "already full: {check:?}"
    );
}

#[test]
fn rt_throttling_passes_only_when_off_and_otherwise_names_the_sysctl() {
    let fake = FakeHost::new();
    let check = host::rt_throttling(&fake.host());
    assert_eq!(check.verdict, Verdict::Warn);
    assert!(check.value.contains("950000"), "{check:?}");
    assert!(
        check
            .fix
            .as_deref()
            .unwrap_or("")
            .contains("sched_rt_runtime_us=-1"),
        "{check:?}"
    );

    fake.write("/proc/sys/kernel/sched_rt_runtime_us", "-1\n");
    assert_eq!(host::rt_throttling(&fake.host()).verdict, Verdict::Pass);
}

#[test]
fn isolation_passes_when_every_checked_cpu_is_isolated_and_names_the_missing_ones() {
    let fake = FakeHost::new();
    fake.write("/sys/devices/system/cpu/isolated", "2-3\n");
    assert_eq!(
        host::isolation(&fake.host(), &[2, 3]).verdict,
        Verdict::Pass
    );

    let check = host::isolation(&fake.host(), &[1, 2]);
    assert_eq!(check.verdict, Verdict::Warn);
    let fix = check.fix.as_deref().expect("a fix");
    assert!(fix.contains("isolcpus=domain,managed_irq,1 "), "{fix}");
    assert!(fix.contains("nohz_full=1"), "{fix}");
}

#[test]
fn a_governor_other_than_performance_warns_and_no_cpufreq_warns_saying_so() {
    let fake = FakeHost::new();
    let check = host::governor(&fake.host(), 1);
    assert_eq!(check.verdict, Verdict::Warn);
    assert!(check.value.contains("no cpufreq"), "{check:?}");

    fake.write(
        "/sys/devices/system/cpu/cpu1/cpufreq/scaling_governor",
        "powersave\n",
    );
    let check = host::governor(&fake.host(), 1);
    assert_eq!(check.verdict, Verdict::Warn);
    assert_eq!(check.value, "powersave");

    fake.write(
        "/sys/devices/system/cpu/cpu1/cpufreq/scaling_governor",
        "performance\n",
    );
    assert_eq!(host::governor(&fake.host(), 1).verdict, Verdict::Pass);
}

#[test]
fn every_checked_cpu_gets_its_own_governor_check_and_an_offline_cpu_fails() {
    let fake = FakeHost::new();
    let report = check_on(&request(&[1, 3, 7]), &fake.host(), &unlimited());
    assert_eq!(report.cpus, vec![1, 3]);
    let governors: Vec<&str> = report
        .checks
        .iter()
        .filter(|c| c.name.starts_with("governor."))
        .map(|c| c.name.as_str())
        .collect();
    assert_eq!(governors, ["governor.cpu1", "governor.cpu3"]);
    let cpus = check_named(&report, "cpus");
    assert_eq!(cpus.verdict, Verdict::Fail);
    assert!(cpus.value.contains("CPU 7 not online"), "{cpus:?}");
}

#[test]
fn without_cpus_asked_every_online_cpu_is_checked() {
    let fake = FakeHost::new();
    let report = check_on(&request(&[]), &fake.host(), &unlimited());
    assert_eq!(report.cpus, vec![0, 1, 2, 3]);
}

#[test]
fn limits_below_the_sets_needs_fail_without_the_capabilities_and_pass_with_them() {
    let fake = FakeHost::new();
    let short = Limits {
        memlock: Ok(Limit {
            soft: Some(8 << 20),
            hard: Some(8 << 20),
        }),
        rtprio: Ok(Limit {
            soft: Some(0),
            hard: Some(0),
        }),
    };
    let report = check_on(&request(&[1]), &fake.host(), &short);
    let rtprio = check_named(&report, "limits.rtprio");
    assert_eq!(rtprio.verdict, Verdict::Fail);
    assert!(rtprio.value.contains("SCHED_FIFO 85"), "{rtprio:?}");
    assert!(
        rtprio.fix.as_deref().unwrap_or("").contains("LimitRTPRIO"),
        "{rtprio:?}"
    );
    let memlock = check_named(&report, "limits.memlock");
    assert_eq!(memlock.verdict, Verdict::Fail);
    assert!(
        memlock
            .fix
            .as_deref()
            .unwrap_or("")
            .contains("LimitMEMLOCK"),
        "{memlock:?}"
    );
    assert_eq!(report.verdict, Verdict::Fail);

    // Root: CAP_SYS_NICE (bit 23) and CAP_IPC_LOCK (bit 14) lift both.
    fake.write(
        "/proc/self/status",
        "Uid:\t0\t0\t0\t0\nCapEff:\t000001fffeffffff\n",
    );
    let report = check_on(&request(&[1]), &fake.host(), &short);
    for name in ["limits.rtprio", "limits.memlock"] {
        let check = check_named(&report, name);
        assert_eq!(check.verdict, Verdict::Pass, "{check:?}");
        assert!(check.value.contains("root"), "{check:?}");
    }
}

#[test]
fn an_rtprio_limit_at_the_sets_priority_passes() {
    let limits = Limits {
        rtprio: Ok(Limit {
            soft: Some(85),
            hard: Some(99),
        }),
        ..unlimited()
    };
    let fake = FakeHost::new();
    let report = check_on(&request(&[1]), &fake.host(), &limits);
    assert_eq!(check_named(&report, "limits.rtprio").verdict, Verdict::Pass);
}

fn baseline(max_us: f64) -> CpuLatency {
    CpuLatency {
        cpu: 1,
        scheduling: "SCHED_FIFO 85".into(),
        fifo: true,
        period_us: 1000.0,
        planned_wakeups: 1000,
        missed_periods: 0,
        wall_s: 1.0,
        figures: LatencyFigures {
            count: 1000,
            p50_us: 20.0,
            p99_us: 40.0,
            p99_9_us: 50.0,
            max_us,
        },
        histogram: Vec::new(),
    }
}

#[test]
fn the_worst_wake_up_fails_at_one_period_and_warns_from_half_of_it() {
    assert_eq!(judge(&baseline(120.0), 0.001).verdict, Verdict::Pass);
    assert_eq!(judge(&baseline(499.0), 0.001).verdict, Verdict::Pass);
    assert_eq!(judge(&baseline(500.0), 0.001).verdict, Verdict::Warn);
    assert_eq!(judge(&baseline(999.0), 0.001).verdict, Verdict::Warn);
    let fail = judge(&baseline(1000.0), 0.001);
    assert_eq!(fail.verdict, Verdict::Fail);
    assert!(
        fail.value.contains("100 % of the 1.0 ms period"),
        "{fail:?}"
    );
    // At 500 Hz the same wake-up is a fifth of the period.
    assert_eq!(judge(&baseline(400.0), 0.002).verdict, Verdict::Pass);
}

#[test]
fn the_refusal_names_each_failing_check_and_what_to_change_and_is_none_without_one() {
    let fake = FakeHost::new();
    fake.write("/proc/sys/kernel/sched_rt_runtime_us", "-1\n");
    let report = check_on(&request(&[1]), &fake.host(), &unlimited());
    assert_eq!(report.verdict, Verdict::Warn, "{:#?}", report.checks);
    assert_eq!(report.refusal(), None);
    assert!(
        report
            .warnings()
            .iter()
            .any(|w| w.starts_with("kernel.preemption:")),
        "{:?}",
        report.warnings()
    );

    let short = Limits {
        rtprio: Ok(Limit {
            soft: Some(0),
            hard: Some(0),
        }),
        ..unlimited()
    };
    let report = check_on(&request(&[1, 9]), &fake.host(), &short);
    let refusal = report.refusal().expect("refused");
    assert!(refusal.contains("2 checks"), "{refusal}");
    assert!(refusal.contains("cpus: CPU 9 not online"), "{refusal}");
    assert!(refusal.contains("limits.rtprio:"), "{refusal}");
    assert!(refusal.contains("LimitRTPRIO=99"), "{refusal}");
}

#[test]
fn the_set_gives_its_pinned_cpus_and_its_highest_priority() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/sets/rig.toml");
    let set = ProcessSet::load(&path).expect("rig set");
    let request = DoctorRequest::for_set(&set, 0.001, Some(1.0));
    assert_eq!(request.cpus, vec![0, 1]);
    assert_eq!(request.needs.max_fifo_priority, Some(85));
    assert!(request.needs.mlockall);
    assert_eq!(request.latency_fifo_priority, Some(85));
}

#[test]
fn a_request_without_a_sane_period_fails_and_runs_no_baseline() {
    let fake = FakeHost::new();
    let mut request = request(&[1]);
    request.period_s = 0.0;
    request.latency_s = Some(1.0);
    let report = check_on(&request, &fake.host(), &unlimited());
    assert_eq!(
        check_named(&report, "emulation_period").verdict,
        Verdict::Fail
    );
    assert!(report.latency.is_none());
}
