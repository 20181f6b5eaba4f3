//! What a process really got, read for every thread from /proc, and the
//! verdict against what it asked for.

use std::collections::BTreeSet;
use std::fmt;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::{RealtimeError, RealtimeRequest};

/// A scheduling policy as the kernel reports it (stat field 41).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(into = "String", try_from = "String")]
pub enum Policy {
    Other,
    Fifo,
    RoundRobin,
    Batch,
    Idle,
    Deadline,
    /// A policy number this module does not know.
    Unknown(u32),
}

impl Policy {
    pub fn from_raw(raw: u32) -> Policy {
        match raw as i32 {
            libc::SCHED_OTHER => Policy::Other,
            libc::SCHED_FIFO => Policy::Fifo,
            libc::SCHED_RR => Policy::RoundRobin,
            libc::SCHED_BATCH => Policy::Batch,
            libc::SCHED_IDLE => Policy::Idle,
            6 => Policy::Deadline, // SCHED_DEADLINE: not in every libc target
            _ => Policy::Unknown(raw),
        }
    }
}

impl fmt::Display for Policy {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Policy::Other => f.write_str("SCHED_OTHER"),
            Policy::Fifo => f.write_str("SCHED_FIFO"),
            Policy::RoundRobin => f.write_str("SCHED_RR"),
            Policy::Batch => f.write_str("SCHED_BATCH"),
            Policy::Idle => f.write_str("SCHED_IDLE"),
            Policy::Deadline => f.write_str("SCHED_DEADLINE"),
            Policy::Unknown(raw) => write!(f, "SCHED_{raw}"),
        }
    }
}

impl From<Policy> for String {
    fn from(policy: Policy) -> String {
        policy.to_string()
    }
}

impl TryFrom<String> for Policy {
    type Error = String;
    fn try_from(name: String) -> Result<Policy, String> {
        Ok(match name.as_str() {
            "SCHED_OTHER" => Policy::Other,
            "SCHED_FIFO" => Policy::Fifo,
            "SCHED_RR" => Policy::RoundRobin,
            "SCHED_BATCH" => Policy::Batch,
            "SCHED_IDLE" => Policy::Idle,
            "SCHED_DEADLINE" => Policy::Deadline,
            other => match other.strip_prefix("SCHED_").map(str::parse) {
                Some(Ok(raw)) => Policy::Unknown(raw),
                _ => return Err(format!("unknown scheduling policy {other:?}")),
            },
        })
    }
}

/// One thread's settings as the kernel has them.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ThreadGrant {
    pub tid: u32,
    /// The thread's comm name (at most 15 bytes).
    pub name: String,
    pub policy: Policy,
    /// rt_priority: 1..=99 under SCHED_FIFO/RR, 0 otherwise.
    pub priority: u32,
    pub cpus: Vec<usize>,
}

/// A process's settings as the kernel has them, for the run summary and
/// `rig ctl status`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ProcessGrant {
    pub pid: u32,
    pub threads: Vec<ThreadGrant>,
    /// VmLck covers all of VmRSS: what mlockall(MCL_CURRENT) leaves.
    pub mlocked: bool,
    pub vm_locked_kb: u64,
    pub vm_rss_kb: u64,
}

impl fmt::Display for ProcessGrant {
    /// One line: the settings the threads share (or each distinct one), and
    /// the memory lock.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let mut groups: Vec<(Policy, u32, &[usize], usize)> = Vec::new();
        for t in &self.threads {
            match groups
                .iter_mut()
                .find(|(p, prio, cpus, _)| *p == t.policy && *prio == t.priority && *cpus == t.cpus)
            {
                Some(group) => group.3 += 1,
                None => groups.push((t.policy, t.priority, &t.cpus, 1)),
            }
        }
        write!(f, "pid {}: ", self.pid)?;
        for (i, (policy, priority, cpus, count)) in groups.iter().enumerate() {
            if i > 0 {
                f.write_str(", ")?;
            }
            let plural = if *count == 1 { "" } else { "s" };
            write!(f, "{count} thread{plural} {policy}")?;
            if *priority > 0 {
                write!(f, "/{priority}")?;
            }
            write!(f, " on CPUs {}", format_cpu_list(cpus))?;
        }
        let lock = if self.mlocked {
            "mlocked"
        } else {
            "not mlocked"
        };
        write!(
            f,
            "; {lock} (VmLck {} kB of VmRSS {} kB)",
            self.vm_locked_kb, self.vm_rss_kb
        )
    }
}

/// Whether a process has what it asked for.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct Verdict {
    pub ok: bool,
    /// One line per thread and setting that differs, or for the memory lock.
    pub problems: Vec<String>,
}

/// Reads the settings of every thread of `pid` and its memory lock from
/// /proc. Works on any process this one may read /proc of, including itself.
pub fn inspect(pid: u32) -> Result<ProcessGrant, RealtimeError> {
    let proc_dir = PathBuf::from(format!("/proc/{pid}"));
    let task_dir = proc_dir.join("task");
    let mut tids = thread_ids(pid)?;
    tids.sort_unstable();

    let mut threads = Vec::with_capacity(tids.len());
    for tid in tids {
        let dir = task_dir.join(tid.to_string());
        // A thread may exit between the listing and the read: skip it.
        let Some(stat_text) = read_if_exists(&dir.join("stat"))? else {
            continue;
        };
        let Some(status_text) = read_if_exists(&dir.join("status"))? else {
            continue;
        };
        let stat = parse_stat(&dir.join("stat"), &stat_text)?;
        let status_path = dir.join("status");
        let cpus_text = status_field(&status_path, &status_text, "Cpus_allowed_list")?;
        let cpus = parse_cpu_list(cpus_text).map_err(|message| RealtimeError::Parse {
            path: status_path.clone(),
            field: "Cpus_allowed_list",
            message,
        })?;
        threads.push(ThreadGrant {
            tid,
            name: stat.name,
            policy: Policy::from_raw(stat.policy),
            priority: stat.rt_priority,
            cpus,
        });
    }
    let status_path = proc_dir.join("status");
    let Some(status_text) = read_if_exists(&status_path)? else {
        return Err(RealtimeError::NoSuchProcess { pid });
    };
    // A zombie keeps its /proc entry but has no memory (and no Vm* fields).
    let zombie = status_field(&status_path, &status_text, "State")?.starts_with('Z');
    if threads.is_empty() || zombie {
        return Err(RealtimeError::NoSuchProcess { pid });
    }
    let vm_locked_kb = status_kb(&status_path, &status_text, "VmLck")?;
    let vm_rss_kb = status_kb(&status_path, &status_text, "VmRSS")?;
    Ok(ProcessGrant {
        pid,
        threads,
        mlocked: is_mlocked(vm_locked_kb, vm_rss_kb),
        vm_locked_kb,
        vm_rss_kb,
    })
}

/// After mlockall(MCL_CURRENT) every mapping is locked and faulted in, so
/// VmLck (the size of the locked mappings) is at least VmRSS; it may exceed
/// it, since PROT_NONE reservations count as locked but are never resident.
/// No other field of /proc/PID/status says more (VmPin is for pinned pages).
/// The slack allows for pages that turn resident between the two reads of
/// the same file (none, in practice) and for the few special mappings
/// The ids of process `pid`'s threads, from `/proc/PID/task`, in no order.
pub(crate) fn thread_ids(pid: u32) -> Result<Vec<u32>, RealtimeError> {
    let task_dir = PathBuf::from(format!("/proc/{pid}/task"));
    let entries = match std::fs::read_dir(&task_dir) {
        Ok(entries) => entries,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return Err(RealtimeError::NoSuchProcess { pid });
        }
        Err(source) => {
            return Err(RealtimeError::Read {
                path: task_dir,
                source,
            });
        }
    };
    let mut tids = Vec::new();
    for entry in entries {
        let entry = entry.map_err(|source| RealtimeError::Read {
            path: task_dir.clone(),
            source,
        })?;
        if let Some(tid) = entry.file_name().to_str().and_then(|s| s.parse().ok()) {
            tids.push(tid);
        }
    }
    Ok(tids)
}

/// mlockall skips.
pub(crate) fn is_mlocked(vm_locked_kb: u64, vm_rss_kb: u64) -> bool {
    const SLACK_KB: u64 = 256;
    vm_locked_kb > 0 && vm_locked_kb + SLACK_KB >= vm_rss_kb
}

pub(crate) fn read_if_exists(path: &Path) -> Result<Option<String>, RealtimeError> {
    match std::fs::read_to_string(path) {
        Ok(text) => Ok(Some(text)),
        // ESRCH shows up when the task is reaped while being read.
        Err(e)
            if e.kind() == std::io::ErrorKind::NotFound
                || e.raw_os_error() == Some(libc::ESRCH) =>
        {
            Ok(None)
        }
        Err(source) => Err(RealtimeError::Read {
            path: path.to_owned(),
            source,
        }),
    }
}

pub(crate) struct Stat {
    pub(crate) name: String,
    pub(crate) rt_priority: u32,
    pub(crate) policy: u32,
}

/// Fields of /proc/PID/task/TID/stat: 2 (comm, in parentheses, may hold
/// spaces and parentheses itself), 40 rt_priority, 41 policy.
pub(crate) fn parse_stat(path: &Path, text: &str) -> Result<Stat, RealtimeError> {
    let parse_error = |field, message: String| RealtimeError::Parse {
        path: path.to_owned(),
        field,
        message,
    };
    let open = text.find('(');
    let close = text.rfind(')');
    let (Some(open), Some(close)) = (open, close) else {
        return Err(parse_error("comm", "no parenthesised comm".to_owned()));
    };
    if close < open {
        return Err(parse_error("comm", "unbalanced parentheses".to_owned()));
    }
    let name = text[open + 1..close].to_owned();
    // After the comm come fields 3, 4, ...
    let rest: Vec<&str> = text[close + 1..].split_whitespace().collect();
    let field = |number: usize, name: &'static str| -> Result<u32, RealtimeError> {
        let raw = rest.get(number - 3).ok_or_else(|| {
            parse_error(
                name,
                format!("missing (the file has {} fields)", rest.len() + 2),
            )
        })?;
        raw.parse()
            .map_err(|e| parse_error(name, format!("{raw:?} is not a number: {e}")))
    };
    Ok(Stat {
        name,
        rt_priority: field(40, "rt_priority")?,
        policy: field(41, "policy")?,
    })
}

pub(crate) fn status_field<'a>(
    path: &Path,
    text: &'a str,
    key: &'static str,
) -> Result<&'a str, RealtimeError> {
    text.lines()
        .find_map(|line| {
            let (k, v) = line.split_once(':')?;
            (k == key).then(|| v.trim())
        })
        .ok_or_else(|| RealtimeError::Parse {
            path: path.to_owned(),
            field: key,
            message: "missing".to_owned(),
        })
}

/// A `kB` field of /proc/PID/status, e.g. `VmLck:` then a tab and `1234 kB`.
pub(crate) fn status_kb(path: &Path, text: &str, key: &'static str) -> Result<u64, RealtimeError> {
    let value = status_field(path, text, key)?;
    value
        .strip_suffix("kB")
        .map(str::trim)
        .and_then(|n| n.parse().ok())
        .ok_or_else(|| RealtimeError::Parse {
            path: path.to_owned(),
            field: key,
            message: format!("{value:?} is not `<n> kB`"),
        })
}

/// The kernel's CPU list format: `0-3,5,7-8`.
pub fn parse_cpu_list(text: &str) -> Result<Vec<usize>, String> {
    let mut cpus = BTreeSet::new();
    for part in text.trim().split(',').filter(|p| !p.is_empty()) {
        let number = |s: &str| {
            s.trim()
                .parse::<usize>()
                .map_err(|e| format!("{s:?} in {text:?} is not a CPU number: {e}"))
        };
        match part.split_once('-') {
            Some((from, to)) => {
                let (from, to) = (number(from)?, number(to)?);
                if from > to {
                    return Err(format!("range {part:?} in {text:?} runs backwards"));
                }
                cpus.extend(from..=to);
            }
            None => {
                cpus.insert(number(part)?);
            }
        }
    }
    if cpus.is_empty() {
        return Err(format!("{text:?} lists no CPU"));
    }
    Ok(cpus.into_iter().collect())
}

/// The inverse of [`parse_cpu_list`] for a sorted list.
pub fn format_cpu_list(cpus: &[usize]) -> String {
    let mut parts: Vec<String> = Vec::new();
    let mut i = 0;
    while i < cpus.len() {
        let start = cpus[i];
        let mut end = start;
        while i + 1 < cpus.len() && cpus[i + 1] == end + 1 {
            i += 1;
            end = cpus[i];
        }
        parts.push(if end == start {
            start.to_string()
        } else {
            format!("{start}-{end}")
        });
        i += 1;
    }
    parts.join(",")
}

/// The CPUs this machine has online (/sys/devices/system/cpu/online).
pub fn online_cpus() -> Result<Vec<usize>, RealtimeError> {
    let path = Path::new("/sys/devices/system/cpu/online");
    let text = std::fs::read_to_string(path).map_err(|source| RealtimeError::Read {
        path: path.to_owned(),
        source,
    })?;
    parse_cpu_list(&text).map_err(|message| RealtimeError::Parse {
        path: path.to_owned(),
        field: "online",
        message,
    })
}

/// Compares what every thread of the process has with what was asked for.
/// Settings that were not asked for are not checked.
pub fn verify(request: &RealtimeRequest, grant: &ProcessGrant) -> Verdict {
    let mut problems = Vec::new();
    let wanted_cpus = request.cpu_set();
    for t in &grant.threads {
        if let Some(priority) = request.sched_fifo_priority
            && (t.policy != Policy::Fifo || t.priority != u32::from(priority))
        {
            problems.push(format!(
                "thread {} ({}): sched_fifo_priority: has {}/{}, wanted SCHED_FIFO/{priority}",
                t.tid, t.name, t.policy, t.priority
            ));
        }
        if let Some(cpus) = &wanted_cpus
            && &t.cpus != cpus
        {
            problems.push(format!(
                "thread {} ({}): cpu_affinity: runs on CPUs {}, wanted {}",
                t.tid,
                t.name,
                format_cpu_list(&t.cpus),
                format_cpu_list(cpus)
            ));
        }
    }
    if request.mlockall && !grant.mlocked {
        problems.push(format!(
            "process {}: mlockall: VmLck {} kB does not cover VmRSS {} kB",
            grant.pid, grant.vm_locked_kb, grant.vm_rss_kb
        ));
    }
    Verdict {
        ok: problems.is_empty(),
        problems,
    }
}
