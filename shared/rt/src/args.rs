//! The real-time options every service takes on its command line.

use crate::{
    Enforcement, FIFO_PRIORITY_MAX, ProcessGrant, RealtimeError, RealtimeRequest, apply_and_check,
};

/// The real-time options every service takes; the supervisor passes them
/// on with [`RealtimeArgs::to_args`].
#[derive(Debug, Clone, Default, PartialEq, Eq, clap::Args)]
pub struct RealtimeArgs {
    /// Pin every thread to these CPUs (comma-separated, e.g. 1 or 0,1).
    #[arg(long = "rt-cpus", value_name = "CPU,...", value_delimiter = ',')]
    pub rt_cpus: Vec<usize>,
    /// Run every thread under SCHED_FIFO at this priority (1-99).
    #[arg(
        long = "rt-fifo-priority",
        value_name = "PRIORITY",
        value_parser = clap::value_parser!(u8).range(1..=i64::from(FIFO_PRIORITY_MAX))
    )]
    pub rt_fifo_priority: Option<u8>,
    /// Lock all current and future memory (mlockall).
    #[arg(long = "rt-mlockall")]
    pub rt_mlockall: bool,
    /// Refuse to run without the settings (rig mode); otherwise only warn.
    #[arg(long = "rt-require")]
    pub rt_require: bool,
}

impl RealtimeArgs {
    pub fn new(request: &RealtimeRequest, enforcement: Enforcement) -> Self {
        RealtimeArgs {
            rt_cpus: request.cpu_set().unwrap_or_default(),
            rt_fifo_priority: request.sched_fifo_priority,
            rt_mlockall: request.mlockall,
            rt_require: enforcement == Enforcement::Require,
        }
    }

    pub fn request(&self) -> RealtimeRequest {
        RealtimeRequest {
            cpu_affinity: (!self.rt_cpus.is_empty()).then(|| self.rt_cpus.clone()),
            sched_fifo_priority: self.rt_fifo_priority,
            mlockall: self.rt_mlockall,
        }
    }

    pub fn enforcement(&self) -> Enforcement {
        if self.rt_require {
            Enforcement::Require
        } else {
            Enforcement::Warn
        }
    }

    /// The options as a command line; empty when nothing is asked for.
    pub fn to_args(&self) -> Vec<String> {
        let mut out = Vec::new();
        if !self.rt_cpus.is_empty() {
            out.push("--rt-cpus".to_owned());
            out.push(
                self.rt_cpus
                    .iter()
                    .map(usize::to_string)
                    .collect::<Vec<_>>()
                    .join(","),
            );
        }
        if let Some(priority) = self.rt_fifo_priority {
            out.push("--rt-fifo-priority".to_owned());
            out.push(priority.to_string());
        }
        if self.rt_mlockall {
            out.push("--rt-mlockall".to_owned());
        }
        if self.rt_require {
            out.push("--rt-require".to_owned());
        }
        out
    }

    /// [`apply_and_check`] with these options.
    pub fn apply_and_check(&self) -> Result<ProcessGrant, RealtimeError> {
        apply_and_check(&self.request(), self.enforcement())
    }
}
