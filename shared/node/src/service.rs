//! A service's `main` and exit codes: what every rigstack binary does
//! around its run (tracing, the stop flag, its real-time settings, the
//! exit code of its error). Re-exported by [`crate::process`].

use rig_rt::RealtimeArgs;

use crate::process::StopFlag;

/// Applies the process's real-time settings to itself; call it before any
/// port or thread exists, so every thread inherits them. In rig mode
/// (`--rt-require`) an error means the process must refuse to run.
pub fn apply_realtime(realtime: &RealtimeArgs) -> Result<(), rig_rt::RealtimeError> {
    if !realtime.request().is_empty() {
        realtime.apply_and_check()?;
    }
    Ok(())
}

/// The exit code of a service that did not get its required real-time settings.
pub const REALTIME_REFUSED: u8 = 4;

/// The exit code of a service that stopped because its disk is full
/// (ENOSPC, EDQUOT): the logger; the supervisor does not restart it.
pub const DISK_FULL: u8 = 6;

/// The exit code of a service that could not listen on its configured
/// address (the viewer: the port is taken, or the address is not this
/// machine's): a restart fares no better, so the supervisor does not
/// restart it.
pub const ADDRESS_IN_USE: u8 = 7;

/// Whether an error, or any error it stems from, is a full disk or quota
/// (ENOSPC, EDQUOT): writing again, or a restart, fares no better.
pub fn is_disk_full(error: &(dyn std::error::Error + 'static)) -> bool {
    let mut next = Some(error);
    while let Some(e) = next {
        if let Some(io) = e.downcast_ref::<std::io::Error>()
            && matches!(
                io.kind(),
                std::io::ErrorKind::StorageFull | std::io::ErrorKind::QuotaExceeded
            )
        {
            return true;
        }
        next = e.source();
    }
    false
}

/// An error and what it stems from on one line, `a: b: c`, as anyhow's
/// `{:#}` prints a chain. Our errors name their cause only as their
/// `source()`, never in their own message as well; a cause that a
/// third-party message already ends with is not repeated.
pub fn error_chain(error: &(dyn std::error::Error + 'static)) -> String {
    let mut text = error.to_string();
    let mut next = error.source();
    while let Some(e) = next {
        let cause = e.to_string();
        if !text.ends_with(&cause) {
            text.push_str(": ");
            text.push_str(&cause);
        }
        next = e.source();
    }
    text
}

/// The exit code of a service whose input is bad: its configuration,
/// scenario or arguments (clap's own exit code for bad arguments too).
pub const BAD_INPUT: u8 = 2;

/// The `main` of a service: tracing to stderr ([`crate::log`]: lossy,
/// counted, never a panic), the stop flag, the service's run, and its exit
/// code (0 done, [`BAD_INPUT`] bad input, 1 anything else).
pub fn service_main<T, E: std::error::Error + 'static>(
    name: &str,
    realtime: &RealtimeArgs,
    run: impl FnOnce(&StopFlag) -> Result<T, E>,
    is_bad_input: impl Fn(&E) -> bool,
    done: impl FnOnce(&T),
) -> std::process::ExitCode {
    service_main_with(
        name,
        realtime,
        run,
        |e| if is_bad_input(e) { BAD_INPUT } else { 1 },
        done,
    )
}

/// [`service_main`] with the exit code of an error chosen by the service
/// (the logger's [`DISK_FULL`], the viewer's [`ADDRESS_IN_USE`]); 0 stays
/// success, so an `exit_code` of 0 is taken as 1.
pub fn service_main_with<T, E: std::error::Error + 'static>(
    name: &str,
    realtime: &RealtimeArgs,
    run: impl FnOnce(&StopFlag) -> Result<T, E>,
    exit_code: impl Fn(&E) -> u8,
    done: impl FnOnce(&T),
) -> std::process::ExitCode {
    use std::process::ExitCode;
    crate::log::init();
    tracing::info!(pid = std::process::id(), "{name} started");
    let stop = match StopFlag::install() {
        Ok(stop) => stop,
        Err(e) => {
            crate::log::stderr_error(format_args!("{name}: cannot install signal handlers: {e}"));
            return ExitCode::FAILURE;
        }
    };
    if let Err(e) = apply_realtime(realtime) {
        crate::log::stderr_error(format_args!("{name}: real-time settings: {e}"));
        return ExitCode::from(REALTIME_REFUSED);
    }
    match run(&stop) {
        Ok(result) => {
            done(&result);
            ExitCode::SUCCESS
        }
        Err(error) => {
            crate::log::stderr_error(format_args!("{name}: {}", error_chain(&error)));
            ExitCode::from(exit_code(&error).max(1))
        }
    }
}
