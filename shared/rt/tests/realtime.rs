//! Real-time settings applied by a real process and read back from /proc.
//!
//! The apply side runs in a child process so the harness's own threads keep
//! their scheduling: a test re-runs this test binary on itself, with
//! [`CHILD_ENV`] set, and in that child the same test plays the child's part
//! ([`act_as_child_if_asked`]) instead of its own. The machine runs tests as root with SCHED_FIFO available
//! (sched_rt_runtime_us = 950000).

use std::io::{BufRead, BufReader, Write};
use std::process::{Child, ChildStdin, Command, Stdio};

use rig_rt::{
    Enforcement, Policy, ProcessGrant, RealtimeError, RealtimeRequest, apply, apply_and_check,
    inspect, online_cpus, verify,
};
use serde::{Deserialize, Serialize};

/// Tells a test that it runs as the child, and what to do.
const CHILD_ENV: &str = "RIG_REALTIME_TEST_CHILD";
/// The child's report line on stdout starts with this.
const REPORT: &str = "RIG-REALTIME-CHILD ";
const WORKERS: [&str; 2] = ["rt-worker-a", "rt-worker-b"];
/// A guard against a hung child, not a timing assertion: the child reports
/// in milliseconds.
const REPORT_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(120);

#[derive(Debug, Serialize, Deserialize)]
struct ChildSpec {
    request: RealtimeRequest,
    enforcement: Enforcement,
    /// Become `nobody` first, so the kernel refuses SCHED_FIFO.
    drop_privileges: bool,
}

#[derive(Debug, Serialize, Deserialize)]
struct ChildReport {
    /// The grant `apply_and_check` returned, or its error.
    result: Result<ProcessGrant, String>,
    worker_tids: Vec<u32>,
}

/// In the child a test started: applies the request, starts two named
/// worker threads (which inherit the settings), reports, holds until its
/// stdin closes, and returns true. In the test itself it returns false.
fn act_as_child_if_asked() -> bool {
    let Ok(spec) = std::env::var(CHILD_ENV) else {
        return false;
    };
    let spec: ChildSpec = serde_json::from_str(&spec).expect("the parent sends a valid spec");
    if spec.drop_privileges {
        drop_to_nobody();
    }
    let result = apply_and_check(&spec.request, spec.enforcement).map_err(|e| e.to_string());
    let (tid_tx, tid_rx) = std::sync::mpsc::channel();
    let (hold_tx, hold_rx) = std::sync::mpsc::channel::<()>();
    let hold_rx = std::sync::Arc::new(std::sync::Mutex::new(hold_rx));
    let workers: Vec<_> = WORKERS
        .iter()
        .map(|name| {
            let tid_tx = tid_tx.clone();
            let hold_rx = std::sync::Arc::clone(&hold_rx);
            std::thread::Builder::new()
                .name((*name).to_owned())
                .spawn(move || {
                    tid_tx
                        .send(nix::unistd::gettid().as_raw() as u32)
                        .expect("parent thread waits");
                    // Blocks (never spins at SCHED_FIFO) until the sender drops.
                    let _ = hold_rx.lock().map(|rx| rx.recv());
                })
                .expect("spawn worker")
        })
        .collect();
    let worker_tids: Vec<u32> = (0..WORKERS.len())
        .map(|_| tid_rx.recv().expect("worker reports its tid"))
        .collect();
    let report = ChildReport {
        result,
        worker_tids,
    };
    let line = serde_json::to_string(&report).expect("report serializes");
    let mut stdout = std::io::stdout().lock();
    writeln!(stdout, "{REPORT}{line}").expect("parent reads stdout");
    stdout.flush().expect("flush");
    drop(stdout);
    // Hold the settings until the parent has looked: it closes our stdin.
    let mut rest = String::new();
    let _ = std::io::stdin().read_line(&mut rest);
    drop(hold_tx);
    for worker in workers {
        worker.join().expect("worker exits");
    }
    true
}

fn drop_to_nobody() {
    const NOBODY: libc::uid_t = 65534;
    // SAFETY: plain syscalls in a throwaway child; glibc applies them to
    // every thread.
    let rc = unsafe {
        libc::setgroups(0, std::ptr::null());
        libc::setresgid(NOBODY, NOBODY, NOBODY);
        libc::setresuid(NOBODY, NOBODY, NOBODY)
    };
    assert_eq!(
        rc,
        0,
        "setresuid(nobody): {}",
        std::io::Error::last_os_error()
    );
}

/// The child, killed if a test fails before it closes the child's stdin.
struct RunningChild {
    child: Child,
    stdin: Option<ChildStdin>,
    report: ChildReport,
}

impl RunningChild {
    fn start(spec: &ChildSpec) -> RunningChild {
        let exe = std::env::current_exe().expect("test binary path");
        // The calling test, re-run alone in the child (libtest names each
        // test's thread after the test).
        let test = std::thread::current()
            .name()
            .expect("libtest names the test thread")
            .to_owned();
        let mut child = Command::new(exe)
            .args([&test, "--exact", "--nocapture", "--test-threads=1"])
            .env(
                CHILD_ENV,
                serde_json::to_string(spec).expect("spec serializes"),
            )
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .spawn()
            .expect("spawn the helper child");
        let stdin = child.stdin.take();
        let stdout = child.stdout.take().expect("piped stdout");
        // Read on a thread, so a child that never reports fails the test
        // instead of hanging it, and drain to EOF, so libtest's last lines
        // in the child do not hit a closed pipe. libtest prints
        // "test NAME ... " before the test runs, so the marker may sit
        // mid-line.
        let (report_tx, report_rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines() {
                let Ok(line) = line else { break };
                if let Some((_, json)) = line.split_once(REPORT) {
                    let _ = report_tx.send(json.to_owned());
                }
            }
        });
        let report = match report_rx.recv_timeout(REPORT_TIMEOUT) {
            Ok(json) => serde_json::from_str(&json).expect("report parses"),
            Err(e) => {
                let _ = child.kill();
                let status = child.wait();
                panic!("the helper child sent no report ({e}); it exited {status:?}");
            }
        };
        RunningChild {
            child,
            stdin,
            report,
        }
    }

    fn pid(&self) -> u32 {
        self.child.id()
    }

    /// Lets the child exit and checks that it did so cleanly.
    fn finish(mut self) {
        drop(self.stdin.take());
        let status = self.child.wait().expect("wait for the child");
        assert!(status.success(), "helper child failed: {status}");
    }
}

impl Drop for RunningChild {
    fn drop(&mut self) {
        if self.stdin.is_some() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// The highest online CPU: on this 2-vCPU machine CPU 1, so the pin is
/// visible (the default affinity is 0-1).
fn last_cpu() -> usize {
    *online_cpus()
        .expect("online CPUs")
        .last()
        .expect("at least one CPU")
}

fn full_request() -> RealtimeRequest {
    RealtimeRequest {
        cpu_affinity: Some(vec![last_cpu()]),
        sched_fifo_priority: Some(80),
        mlockall: true,
    }
}

#[test]
fn every_thread_of_a_process_gets_the_requested_fifo_priority_affinity_and_memory_lock() {
    if act_as_child_if_asked() {
        return;
    }
    let request = full_request();
    let child = RunningChild::start(&ChildSpec {
        request: request.clone(),
        enforcement: Enforcement::Require,
        drop_privileges: false,
    });
    let own = child.report.result.as_ref().expect("granted under Require");
    assert_eq!(own.pid, child.pid());

    // The parent's view, as the supervisor would take it.
    let grant = inspect(child.pid()).expect("inspect the child");
    let tids: Vec<u32> = grant.threads.iter().map(|t| t.tid).collect();
    for tid in &child.report.worker_tids {
        assert!(tids.contains(tid), "worker {tid} missing from {tids:?}");
    }
    // libtest's main thread, the test thread and the two workers.
    assert!(grant.threads.len() >= 4, "{grant:?}");
    for t in &grant.threads {
        assert_eq!(t.policy, Policy::Fifo, "thread {} ({})", t.tid, t.name);
        assert_eq!(t.priority, 80, "thread {} ({})", t.tid, t.name);
        assert_eq!(t.cpus, vec![last_cpu()], "thread {} ({})", t.tid, t.name);
    }
    let names: Vec<&str> = grant.threads.iter().map(|t| t.name.as_str()).collect();
    for worker in WORKERS {
        assert!(names.contains(&worker), "{names:?}");
    }
    assert!(grant.mlocked, "{grant}");
    assert!(grant.vm_locked_kb >= grant.vm_rss_kb, "{grant}");
    let verdict = verify(&request, &grant);
    assert!(verdict.ok, "{:?}", verdict.problems);
    eprintln!("granted: {grant}");
    child.finish();
}

#[test]
fn verify_flags_the_one_thread_that_was_changed_back_to_sched_other() {
    if act_as_child_if_asked() {
        return;
    }
    let request = full_request();
    let child = RunningChild::start(&ChildSpec {
        request: request.clone(),
        enforcement: Enforcement::Require,
        drop_privileges: false,
    });
    let victim = child.report.worker_tids[1];
    let param = libc::sched_param { sched_priority: 0 };
    // SAFETY: plain syscall on a tid of our own child.
    let rc = unsafe { libc::sched_setscheduler(victim as i32, libc::SCHED_OTHER, &param) };
    assert_eq!(rc, 0, "{}", std::io::Error::last_os_error());

    let grant = inspect(child.pid()).expect("inspect the child");
    let changed = grant
        .threads
        .iter()
        .find(|t| t.tid == victim)
        .expect("victim thread listed");
    assert_eq!(changed.policy, Policy::Other);
    assert_eq!(changed.priority, 0);

    let verdict = verify(&request, &grant);
    assert!(!verdict.ok);
    assert_eq!(verdict.problems.len(), 1, "{:?}", verdict.problems);
    let problem = &verdict.problems[0];
    assert!(
        problem.contains(&format!("thread {victim} ({})", WORKERS[1])),
        "{problem}"
    );
    assert!(problem.contains("sched_fifo_priority"), "{problem}");
    assert!(problem.contains("SCHED_OTHER"), "{problem}");
    child.finish();
}

#[test]
fn an_unprivileged_process_refuses_to_run_under_require_and_runs_with_a_warning_under_warn() {
    if act_as_child_if_asked() {
        return;
    }
    let request = RealtimeRequest {
        cpu_affinity: None,
        sched_fifo_priority: Some(10),
        mlockall: false,
    };
    let required = RunningChild::start(&ChildSpec {
        request: request.clone(),
        enforcement: Enforcement::Require,
        drop_privileges: true,
    });
    let error = required
        .report
        .result
        .as_ref()
        .expect_err("nobody may not use SCHED_FIFO");
    assert!(
        error.contains("did not get its real-time settings"),
        "{error}"
    );
    assert!(
        error.contains("sched_fifo_priority: sched_setscheduler"),
        "{error}"
    );
    assert!(error.contains("EPERM"), "{error}");
    required.finish();

    let warned = RunningChild::start(&ChildSpec {
        request,
        enforcement: Enforcement::Warn,
        drop_privileges: true,
    });
    let grant = warned.report.result.as_ref().expect("Warn runs anyway");
    assert!(
        grant.threads.iter().all(|t| t.policy == Policy::Other),
        "{grant}"
    );
    warned.finish();
}

#[test]
fn inspect_reads_the_calling_process_itself() {
    let grant = inspect(std::process::id()).expect("inspect self");
    assert_eq!(grant.pid, std::process::id());
    let me = nix::unistd::gettid().as_raw() as u32;
    assert!(grant.threads.iter().any(|t| t.tid == me), "{grant:?}");
    assert!(grant.threads.iter().all(|t| !t.cpus.is_empty()));
}

#[test]
fn inspect_of_a_pid_that_does_not_exist_is_an_error_naming_the_pid() {
    // Pids are below pid_max, so pid_max itself never exists.
    let pid_max: u32 = std::fs::read_to_string("/proc/sys/kernel/pid_max")
        .expect("pid_max")
        .trim()
        .parse()
        .expect("pid_max is a number");
    match inspect(pid_max) {
        Err(error @ RealtimeError::NoSuchProcess { pid }) => {
            assert_eq!(pid, pid_max);
            assert!(error.to_string().contains(&pid_max.to_string()), "{error}");
        }
        other => panic!("inspect({pid_max}) gave {other:?}"),
    }
}

#[test]
fn inspect_of_an_exited_child_not_yet_reaped_is_an_error_naming_the_pid() {
    let mut child = Command::new("true").spawn().expect("spawn true");
    let pid = child.id();
    // Wait for the exit without reaping it: the child stays a zombie.
    let options = nix::sys::wait::WaitPidFlag::WEXITED | nix::sys::wait::WaitPidFlag::WNOWAIT;
    nix::sys::wait::waitid(
        nix::sys::wait::Id::Pid(nix::unistd::Pid::from_raw(pid as i32)),
        options,
    )
    .expect("waitid");
    let result = inspect(pid);
    let _ = child.wait();
    match result {
        Err(error @ RealtimeError::NoSuchProcess { .. }) => {
            assert!(error.to_string().contains(&pid.to_string()), "{error}");
        }
        other => panic!("inspect of zombie {pid} gave {other:?}"),
    }
}

#[test]
fn a_cpu_beyond_the_machine_is_refused_at_validation_before_anything_is_applied() {
    let beyond = last_cpu() + 1;
    let request = RealtimeRequest {
        cpu_affinity: Some(vec![0, beyond]),
        sched_fifo_priority: None,
        mlockall: false,
    };
    match request.validate() {
        Err(RealtimeError::InvalidRequest { field, message }) => {
            assert_eq!(field, "cpu_affinity");
            assert!(message.contains(&format!("CPU {beyond}")), "{message}");
        }
        other => panic!("{other:?}"),
    }
    // apply validates first, so it changes nothing in this process.
    assert!(matches!(
        apply(&request),
        Err(RealtimeError::InvalidRequest {
            field: "cpu_affinity",
            ..
        })
    ));
}
