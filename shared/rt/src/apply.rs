//! Applying a request to the calling process, and judging what it got.

use nix::sched::{CpuSet, sched_setaffinity};
use nix::sys::mman::{MlockAllFlags, mlockall};
use nix::unistd::Pid;

use crate::inspect::thread_ids;
use crate::{
    Applied, Enforcement, Outcome, ProcessGrant, RealtimeError, RealtimeRequest, Verdict,
    format_cpu_list, inspect, verify,
};

/// Applies `request` to the calling process: affinity and SCHED_FIFO to
/// every thread it has now (threads started later inherit them from their
/// creator), then mlockall. Only an invalid request is an error; a call the
/// kernel refuses is recorded in [`Applied`].
pub fn apply(request: &RealtimeRequest) -> Result<Applied, RealtimeError> {
    request.validate()?;
    let tids = self_tids()?;

    let cpu_affinity = match request.cpu_set() {
        None => Outcome::NotRequested,
        Some(cpus) => set_affinity(&tids, &cpus),
    };
    // Lock memory before raising the priority, so the page faults of
    // MCL_CURRENT do not run at SCHED_FIFO.
    let mlockall_outcome = if request.mlockall {
        match mlockall(MlockAllFlags::MCL_CURRENT | MlockAllFlags::MCL_FUTURE) {
            Ok(()) => Outcome::Granted,
            Err(errno) => Outcome::Failed(format!(
                "mlockall(MCL_CURRENT | MCL_FUTURE): {errno} ({})",
                errno.desc()
            )),
        }
    } else {
        Outcome::NotRequested
    };
    let sched_fifo_priority = match request.sched_fifo_priority {
        None => Outcome::NotRequested,
        Some(priority) => set_fifo(&tids, priority),
    };
    Ok(Applied {
        cpu_affinity,
        sched_fifo_priority,
        mlockall: mlockall_outcome,
    })
}

fn set_affinity(tids: &[u32], cpus: &[usize]) -> Outcome {
    let mut set = CpuSet::new();
    for &cpu in cpus {
        if let Err(errno) = set.set(cpu) {
            return Outcome::Failed(format!("CPU {cpu} does not fit a cpu_set_t: {errno}"));
        }
    }
    for &tid in tids {
        if let Err(errno) = sched_setaffinity(Pid::from_raw(tid as i32), &set) {
            // A thread that exited since we listed it is no failure.
            if errno == nix::errno::Errno::ESRCH {
                continue;
            }
            return Outcome::Failed(format!(
                "sched_setaffinity(tid {tid}, CPUs {}): {errno} ({})",
                format_cpu_list(cpus),
                errno.desc()
            ));
        }
    }
    Outcome::Granted
}

fn set_fifo(tids: &[u32], priority: u8) -> Outcome {
    let param = libc::sched_param {
        sched_priority: i32::from(priority),
    };
    for &tid in tids {
        // SAFETY: plain syscall wrapper; `param` outlives the call. On Linux
        // a tid addresses one thread.
        let rc = unsafe { libc::sched_setscheduler(tid as i32, libc::SCHED_FIFO, &param) };
        if rc != 0 {
            let errno = nix::errno::Errno::last();
            if errno == nix::errno::Errno::ESRCH {
                continue;
            }
            return Outcome::Failed(format!(
                "sched_setscheduler(tid {tid}, SCHED_FIFO, {priority}): {errno} ({})",
                errno.desc()
            ));
        }
    }
    Outcome::Granted
}

fn self_tids() -> Result<Vec<u32>, RealtimeError> {
    let mut tids = thread_ids(std::process::id())?;
    // The caller first: it is the one whose settings later threads inherit.
    let me = nix::unistd::gettid().as_raw() as u32;
    tids.sort_by_key(|&tid| tid != me);
    Ok(tids)
}

/// Applies `request` to this process, reads back what every thread got and
/// verifies it. With [`Enforcement::Require`] a shortfall is an error (the
/// process must then refuse to run); with [`Enforcement::Warn`] each problem
/// is a warning and the grant is returned. Logs the grant either way.
pub fn apply_and_check(
    request: &RealtimeRequest,
    enforcement: Enforcement,
) -> Result<ProcessGrant, RealtimeError> {
    let applied = apply(request)?;
    let grant = inspect(std::process::id())?;
    let verdict = verify(request, &grant);
    judge(&applied, grant, verdict, enforcement)
}

/// The decision of [`apply_and_check`], apart from the syscalls.
pub(crate) fn judge(
    applied: &Applied,
    grant: ProcessGrant,
    verdict: Verdict,
    enforcement: Enforcement,
) -> Result<ProcessGrant, RealtimeError> {
    // The failed call says why (EPERM, ENOMEM, ...); the verdict says what
    // the threads ended up with. Report both.
    let mut problems = applied.failures();
    problems.extend(verdict.problems);
    if problems.is_empty() {
        tracing::info!(grant = %grant, "real-time settings granted");
        return Ok(grant);
    }
    match enforcement {
        Enforcement::Require => {
            tracing::error!(grant = %grant, "real-time settings not granted");
            Err(RealtimeError::NotGranted {
                pid: grant.pid,
                problems,
            })
        }
        Enforcement::Warn => {
            for problem in &problems {
                tracing::warn!(problem = %problem, "real-time setting not granted");
            }
            tracing::info!(grant = %grant, "real-time settings granted (partly)");
            Ok(grant)
        }
    }
}
