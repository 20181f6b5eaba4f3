//! The host's settings, read from /proc and /sys (under a root directory, so
//! tests can fake them) and from the process's limits, each judged into a
//! [`Check`].

use std::path::PathBuf;

use rig_rt::{format_cpu_list, parse_cpu_list};

use super::{Check, RealtimeNeeds};

/// Where /proc and /sys are: `/` on the machine itself.
#[derive(Debug, Clone)]
pub(crate) struct Host {
    root: PathBuf,
}

impl Host {
    pub(crate) fn system() -> Host {
        Host { root: "/".into() }
    }

    #[cfg(test)]
    pub(crate) fn at(root: impl Into<PathBuf>) -> Host {
        Host { root: root.into() }
    }

    /// The file at absolute `path` (e.g. `/proc/cmdline`) on this host.
    fn path(&self, path: &str) -> PathBuf {
        self.root.join(path.trim_start_matches('/'))
    }

    /// The file's text, trimmed; the error names the file.
    fn read(&self, path: &str) -> Result<String, String> {
        std::fs::read_to_string(self.path(path))
            .map(|text| text.trim().to_owned())
            .map_err(|e| format!("{path}: {e}"))
    }

    fn exists(&self, path: &str) -> bool {
        self.path(path).exists()
    }

    /// The value of `key=` on the kernel command line.
    fn cmdline_value(&self, key: &str) -> Option<String> {
        let cmdline = self.read("/proc/cmdline").ok()?;
        cmdline
            .split_whitespace()
            .find_map(|word| word.strip_prefix(key)?.strip_prefix('='))
            .map(str::to_owned)
    }
}

const ONLINE: &str = "/sys/devices/system/cpu/online";

/// A kernel CPU list file; empty (or `(null)`, as nohz_full reads when
/// unset) is no CPU.
fn cpu_list(text: &str) -> Result<Vec<usize>, String> {
    match text.trim() {
        "" | "(null)" => Ok(Vec::new()),
        text => parse_cpu_list(text),
    }
}

fn list_or_none(cpus: &[usize]) -> String {
    if cpus.is_empty() {
        "none".to_owned()
    } else {
        format_cpu_list(cpus)
    }
}

/// The CPUs to check: those asked for that are online (all online ones
/// when none is asked for), and a failing `cpus` check for any that is not.
pub(crate) fn select_cpus(host: &Host, wanted: &[usize]) -> (Vec<usize>, Option<Check>) {
    let online = match host.read(ONLINE).and_then(|text| cpu_list(&text)) {
        Ok(online) => online,
        Err(e) => {
            // Without the list, take the request as it is (or CPU 0).
            let cpus = if wanted.is_empty() {
                vec![0]
            } else {
                wanted.to_vec()
            };
            let check = Check::warn(
                "cpus",
                format!(
                    "online CPUs unknown ({e}); checking {}",
                    format_cpu_list(&cpus)
                ),
                "mount sysfs at /sys",
            );
            return (cpus, Some(check));
        }
    };
    if wanted.is_empty() {
        return (online, None);
    }
    let (present, absent): (Vec<usize>, Vec<usize>) =
        wanted.iter().partition(|cpu| online.contains(cpu));
    let check = (!absent.is_empty()).then(|| {
        Check::fail(
            "cpus",
            format!(
                "{} {} not online (online: {})",
                if absent.len() == 1 { "CPU" } else { "CPUs" },
                format_cpu_list(&absent),
                format_cpu_list(&online)
            ),
            "pin the set's processes (`realtime.cpu_affinity`) to online CPUs, or bring the CPUs online",
        )
    });
    (present, check)
}

/// The kernel's preemption model.
pub(crate) fn preemption(host: &Host) -> Check {
    const NAME: &str = "kernel.preemption";
    let release = host
        .read("/proc/sys/kernel/osrelease")
        .unwrap_or_else(|_| "unknown release".to_owned());
    // `uname -v`: the build's flags, e.g. "#1 SMP PREEMPT_DYNAMIC ...".
    let version = host.read("/proc/sys/kernel/version").unwrap_or_default();
    let realtime_flag = host.read("/sys/kernel/realtime").is_ok_and(|v| v == "1");
    if realtime_flag || version.contains("PREEMPT_RT") {
        return Check::pass(NAME, format!("PREEMPT_RT ({release})"));
    }
    const RT_FIX: &str =
        "install a PREEMPT_RT kernel (Debian: linux-image-rt-amd64) for bounded wake-up latency";
    if version.contains("PREEMPT_DYNAMIC") {
        // The mode in force: debugfs marks it "(full)"; else the boot flag.
        let mode = host
            .read("/sys/kernel/debug/sched/preempt")
            .ok()
            .and_then(|modes| {
                modes
                    .split_whitespace()
                    .find_map(|m| m.strip_prefix('(')?.strip_suffix(')').map(str::to_owned))
            })
            .map(|mode| format!("mode {mode} (/sys/kernel/debug/sched/preempt)"))
            .or_else(|| {
                host.cmdline_value("preempt")
                    .map(|mode| format!("mode {mode} (preempt= on the kernel command line)"))
            });
        let full = mode.as_deref().is_some_and(|m| m.starts_with("mode full"));
        let mode =
            mode.unwrap_or_else(|| "mode unknown (/sys/kernel/debug/sched/preempt not readable; no preempt= on the command line)".to_owned());
        let fix = if full {
            RT_FIX.to_owned()
        } else {
            format!("{RT_FIX}; until then boot with preempt=full")
        };
        return Check::warn(
            NAME,
            format!("PREEMPT_DYNAMIC, {mode}, not PREEMPT_RT ({release})"),
            fix,
        );
    }
    if version.split_whitespace().any(|w| w == "PREEMPT") {
        return Check::warn(
            NAME,
            format!("PREEMPT (preemptible, not PREEMPT_RT) ({release})"),
            RT_FIX,
        );
    }
    Check::warn(
        NAME,
        format!(
            "no forced preemption (PREEMPT_NONE or PREEMPT_VOLUNTARY) ({release}; `uname -v`: {version:?})"
        ),
        RT_FIX,
    )
}

/// RT throttling: the share of each period SCHED_FIFO tasks may take.
pub(crate) fn rt_throttling(host: &Host) -> Check {
    const NAME: &str = "rt_throttling";
    let read = |path: &str| -> Result<i64, String> {
        let text = host.read(path)?;
        text.parse()
            .map_err(|e| format!("{path}: {text:?} is no number: {e}"))
    };
    let runtime = read("/proc/sys/kernel/sched_rt_runtime_us");
    let period = read("/proc/sys/kernel/sched_rt_period_us");
    match (runtime, period) {
        (Ok(-1), _) => Check::pass(NAME, "off (sched_rt_runtime_us = -1)"),
        (Ok(runtime), Ok(period)) => Check::warn(
            NAME,
            format!(
                "on: SCHED_FIFO tasks may use {runtime} µs of every {period} µs per CPU ({:.0} %)",
                runtime as f64 / period as f64 * 100.0
            ),
            format!(
                "sysctl -w kernel.sched_rt_runtime_us=-1 (and persist it in /etc/sysctl.d/): a CPU whose real-time tasks use their budget runs none of them for the rest of the period ({} µs)",
                period - runtime
            ),
        ),
        (Err(e), _) | (_, Err(e)) => Check::warn(
            NAME,
            format!("unknown: {e}"),
            "mount procfs at /proc, or check the RT throttling settings by hand",
        ),
    }
}

/// CPU isolation of `cpus`: isolcpus (the `isolated` list) and nohz_full.
pub(crate) fn isolation(host: &Host, cpus: &[usize]) -> Check {
    const NAME: &str = "cpu_isolation";
    let isolated = match host
        .read("/sys/devices/system/cpu/isolated")
        .and_then(|text| cpu_list(&text))
    {
        Ok(isolated) => isolated,
        Err(e) => {
            return Check::warn(
                NAME,
                format!("unknown: {e}"),
                "mount sysfs at /sys, or check isolcpus by hand",
            );
        }
    };
    let nohz_full = if host.exists("/sys/devices/system/cpu/nohz_full") {
        host.read("/sys/devices/system/cpu/nohz_full")
            .and_then(|text| cpu_list(&text))
            .map_or_else(|e| format!("unknown ({e})"), |cpus| list_or_none(&cpus))
    } else {
        "not in this kernel".to_owned()
    };
    let isolcpus = host
        .cmdline_value("isolcpus")
        .map_or_else(String::new, |v| format!("; isolcpus={v}"));
    let missing: Vec<usize> = cpus
        .iter()
        .copied()
        .filter(|cpu| !isolated.contains(cpu))
        .collect();
    let value = format!(
        "CPUs {} checked; isolated: {}; nohz_full: {nohz_full}{isolcpus}",
        list_or_none(cpus),
        list_or_none(&isolated)
    );
    if missing.is_empty() {
        return Check::pass(NAME, value);
    }
    let m = format_cpu_list(&missing);
    let (cpu, it) = if missing.len() == 1 {
        ("CPU", "it")
    } else {
        ("CPUs", "them")
    };
    Check::warn(
        NAME,
        value,
        format!(
            "{cpu} {m} not isolated: other tasks and interrupts share {it}; boot with isolcpus=domain,managed_irq,{m} nohz_full={m} rcu_nocbs={m} (isolate the 1 kHz processes' CPUs and keep one for the rest of the system)"
        ),
    )
}

/// The frequency governor of `cpu`.
pub(crate) fn governor(host: &Host, cpu: usize) -> Check {
    let name = format!("governor.cpu{cpu}");
    let cpufreq = format!("/sys/devices/system/cpu/cpu{cpu}/cpufreq");
    if !host.exists(&cpufreq) {
        return Check::warn(
            name,
            format!("no cpufreq for CPU {cpu} ({cpufreq} absent: a VM, or no frequency driver)"),
            "on the rig PC, run the CPU at a fixed frequency: load its cpufreq driver and set the `performance` governor, or fix the frequency in the firmware",
        );
    }
    match host.read(&format!("{cpufreq}/scaling_governor")) {
        Ok(governor) if governor == "performance" => Check::pass(name, governor),
        Ok(governor) => Check::warn(
            name,
            governor,
            format!(
                "cpupower -c {cpu} frequency-set -g performance (or write `performance` to {cpufreq}/scaling_governor): a governor that lowers the clock lengthens each tick's work and its wake-ups"
            ),
        ),
        Err(e) => Check::warn(
            name,
            format!("unknown: {e}"),
            format!("check {cpufreq}/scaling_governor by hand"),
        ),
    }
}

/// A resource limit's soft and hard values; `None` is unlimited.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Limit {
    pub(crate) soft: Option<u64>,
    pub(crate) hard: Option<u64>,
}

impl Limit {
    fn show(value: Option<u64>, unit: &str) -> String {
        value.map_or_else(|| "unlimited".to_owned(), |v| format!("{v}{unit}"))
    }

    fn describe(&self, unit: &str) -> String {
        format!(
            "soft {}, hard {}",
            Self::show(self.soft, unit),
            Self::show(self.hard, unit)
        )
    }
}

/// The limits of the process that runs the doctor (and would start the set:
/// its children inherit them).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Limits {
    /// RLIMIT_MEMLOCK, bytes.
    pub(crate) memlock: Result<Limit, nix::errno::Errno>,
    /// RLIMIT_RTPRIO, a priority.
    pub(crate) rtprio: Result<Limit, nix::errno::Errno>,
}

impl Limits {
    pub(crate) fn of_process() -> Limits {
        use nix::sys::resource::{RLIM_INFINITY, Resource, getrlimit};
        let get = |resource| {
            getrlimit(resource).map(|(soft, hard)| {
                let finite = |v: u64| (v != RLIM_INFINITY).then_some(v);
                Limit {
                    soft: finite(soft),
                    hard: finite(hard),
                }
            })
        };
        Limits {
            memlock: get(Resource::RLIMIT_MEMLOCK),
            rtprio: get(Resource::RLIMIT_RTPRIO),
        }
    }
}

/// The capabilities that lift the two limits, from the process's
/// effective set.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Capabilities {
    pub(crate) sys_nice: bool,
    pub(crate) ipc_lock: bool,
    pub(crate) root: bool,
}

impl Capabilities {
    const CAP_IPC_LOCK: u32 = 14;
    const CAP_SYS_NICE: u32 = 23;

    /// From `/proc/self/status` (`CapEff`, `Uid`); unreadable: none.
    pub(crate) fn read(host: &Host) -> Capabilities {
        let status = host.read("/proc/self/status").unwrap_or_default();
        let field = |key: &str| {
            status
                .lines()
                .find_map(|line| line.strip_prefix(key))
                .map(str::trim)
        };
        let effective = field("CapEff:")
            .and_then(|hex| u64::from_str_radix(hex, 16).ok())
            .unwrap_or(0);
        let root = field("Uid:")
            .and_then(|uids| uids.split_whitespace().nth(1))
            .is_some_and(|euid| euid == "0");
        Capabilities {
            sys_nice: effective & (1 << Self::CAP_SYS_NICE) != 0,
            ipc_lock: effective & (1 << Self::CAP_IPC_LOCK) != 0,
            root,
        }
    }

    fn who(&self) -> &'static str {
        if self.root { "root, " } else { "" }
    }
}

/// RLIMIT_RTPRIO against the set's highest SCHED_FIFO priority.
pub(crate) fn rtprio(limits: &Limits, caps: &Capabilities, needs: &RealtimeNeeds) -> Check {
    const NAME: &str = "limits.rtprio";
    let limit = match limits.rtprio {
        Ok(limit) => limit,
        Err(e) => {
            return Check::warn(
                NAME,
                format!("getrlimit(RLIMIT_RTPRIO): {e}"),
                "check `ulimit -r` by hand",
            );
        }
    };
    let value = limit.describe("");
    let Some(needed) = needs.max_fifo_priority else {
        return Check::pass(NAME, format!("{value}; the set asks no SCHED_FIFO"));
    };
    if caps.sys_nice {
        return Check::pass(
            NAME,
            format!(
                "{value}; {}CAP_SYS_NICE covers SCHED_FIFO {needed}",
                caps.who()
            ),
        );
    }
    if limit.soft.is_none_or(|soft| soft >= u64::from(needed)) {
        return Check::pass(
            NAME,
            format!("{value}: covers SCHED_FIFO {needed} of the set"),
        );
    }
    Check::fail(
        NAME,
        format!("{value}: below SCHED_FIFO {needed} of the set, and no CAP_SYS_NICE"),
        "LimitRTPRIO=99 in the unit (config/systemd/rigstack.service sets it), or `rig - rtprio 99` in /etc/security/limits.conf for a shell",
    )
}

/// RLIMIT_MEMLOCK against the set's mlockall.
pub(crate) fn memlock(limits: &Limits, caps: &Capabilities, needs: &RealtimeNeeds) -> Check {
    const NAME: &str = "limits.memlock";
    let limit = match limits.memlock {
        Ok(limit) => limit,
        Err(e) => {
            return Check::warn(
                NAME,
                format!("getrlimit(RLIMIT_MEMLOCK): {e}"),
                "check `ulimit -l` by hand",
            );
        }
    };
    let kib = |v: Option<u64>| v.map(|bytes| bytes / 1024);
    let value = Limit {
        soft: kib(limit.soft),
        hard: kib(limit.hard),
    }
    .describe(" KiB");
    if !needs.mlockall {
        return Check::pass(NAME, format!("{value}; the set locks no memory"));
    }
    if caps.ipc_lock {
        return Check::pass(
            NAME,
            format!("{value}; {}CAP_IPC_LOCK covers mlockall", caps.who()),
        );
    }
    if limit.soft.is_none() {
        return Check::pass(NAME, format!("{value}: covers mlockall"));
    }
    // mlockall(MCL_FUTURE) makes every later mapping fail once the limit
    // is reached, and the processes' mappings (iceoryx2's shared memory,
    // thread stacks) have no bound the doctor could check against.
    Check::fail(
        NAME,
        format!("{value}: mlockall of the set needs it unlimited, and no CAP_IPC_LOCK"),
        "LimitMEMLOCK=infinity in the unit (config/systemd/rigstack.service sets it), or `rig - memlock unlimited` in /etc/security/limits.conf for a shell",
    )
}
