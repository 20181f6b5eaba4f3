//! `rig-bench swaps`: the emulator's tick-to-command latency in a realtime
//! run of the supervised set while the ABS controller is hot-swapped N
//! times, next to a run of the same set without swaps, in the same
//! benchmark; and the time from each `swap-abs` until the new controller is
//! active.
//!
//! Both phases run the whole scenario through `rig test` in realtime; the tick owner times every tick
//! from its frame to its command and the summary carries the percentiles.
//! Swaps go through `rig ctl`, one after another, alternating the slip
//! regulator and the rule-based controller. A watchdog trip (the VM stalls
//! for tens of ms now and then) is reset through `rig ctl reset` and counted.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use rig_tick::{LatencyMeter, LatencySummary};

pub struct SwapPhase {
    pub name: &'static str,
    pub summary: serde_json::Value,
    pub swaps_requested: u32,
    pub trips_reset: u32,
}

impl SwapPhase {
    /// The run's tick-to-command latency, from its summary.
    pub fn command_latency(&self) -> Option<LatencySummary> {
        serde_json::from_value(self.summary["command_latency"].clone()).ok()
    }
}

fn ctl(rig: &Path, socket: &Path, args: &[&str]) -> Result<(bool, String)> {
    let out = Command::new(rig)
        .arg("ctl")
        .arg("--socket")
        .arg(socket)
        .args(args)
        .output()
        .context("running rig ctl")?;
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    Ok((out.status.success(), text))
}

fn status(rig: &Path, socket: &Path) -> Option<serde_json::Value> {
    let (ok, text) = ctl(rig, socket, &["status", "--json"]).ok()?;
    if !ok {
        return None;
    }
    serde_json::from_str::<serde_json::Value>(&text)
        .ok()
        .map(|r| r["status"].clone())
}

/// Runs one phase: `rig test` in realtime, with `swaps` hot swaps.
pub fn phase(
    name: &'static str,
    rig: &Path,
    scenario: &Path,
    out: &Path,
    swaps: u32,
) -> Result<SwapPhase> {
    let pid = std::process::id();
    let prefix = format!("rs{pid}{name}_");
    let root = format!("/tmp/rs{pid}{name}/");
    let socket = PathBuf::from(format!("/tmp/rs{pid}{name}.sock"));
    let mut child: Child = Command::new(rig)
        .arg("test")
        .arg(scenario)
        .args(["--clock", "realtime", "--out"])
        .arg(out)
        .args(["--ipc-prefix", &prefix, "--ipc-root", &root, "--ctl-socket"])
        .arg(&socket)
        .env("RUST_LOG", "error")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .context("starting rig test")?;
    let mut requested = 0;
    let mut trips_reset = 0;
    let deadline = Instant::now() + Duration::from_secs(600);
    // Wait for the run.
    while status(rig, &socket).is_none_or(|s| s["tick"].as_u64().unwrap_or(0) < 500) {
        if child.try_wait()?.is_some() {
            bail!("{name}: rig test ended before it ran");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let controllers = ["slip_regulator", "rule_based"];
    while requested < swaps && Instant::now() < deadline {
        if child.try_wait()?.is_some() {
            break;
        }
        let Some(s) = status(rig, &socket) else { break };
        if !s["tripped"].is_null() {
            let _ = ctl(rig, &socket, &["reset"]);
            trips_reset += 1;
            std::thread::sleep(Duration::from_millis(50));
            continue;
        }
        let controller = controllers[requested as usize % 2];
        let (ok, text) = ctl(rig, &socket, &["swap-abs", "--controller", controller])?;
        if !ok {
            std::thread::sleep(Duration::from_millis(20));
            if text.contains("still in progress") || text.contains("tripped") {
                continue;
            }
            bail!("{name}: swap refused: {text}");
        }
        requested += 1;
        // Until this swap is over.
        loop {
            std::thread::sleep(Duration::from_millis(10));
            let Some(s) = status(rig, &socket) else { break };
            let swap = s["swap"].as_str().unwrap_or_default().to_owned();
            if !swap.contains("InProgress") {
                break;
            }
        }
    }
    // Both phases run the whole scenario, so they time the same ticks.
    let _ = child.wait()?;
    let text = std::fs::read_to_string(out.join("summary.json"))
        .with_context(|| format!("{name}: reading the summary"))?;
    Ok(SwapPhase {
        name,
        summary: serde_json::from_str(&text)?,
        swaps_requested: requested,
        trips_reset,
    })
}

pub fn report(phases: &[SwapPhase]) -> Result<()> {
    for p in phases {
        let l = p.command_latency();
        let us = |field: fn(&LatencySummary) -> f64| l.as_ref().map_or(f64::NAN, field);
        println!(
            "{:<8} ticks {:>6}  command latency p50 {:>7.1} us  p90 {:>7.1} us  p99 {:>8.1} us  p99.9 {:>8.1} us  max {:>9.1} us  deadline misses {}  swaps {}  trips reset {}",
            p.name,
            l.map_or(0, |l| l.samples),
            us(|l| l.p50_us),
            us(|l| l.p90_us),
            us(|l| l.p99_us),
            us(|l| l.p999_us),
            us(|l| l.max_us),
            p.summary["deadline_misses"],
            p.swaps_requested,
            p.trips_reset,
        );
    }
    if let [none, swaps] = phases {
        let (a, b) = (none.command_latency(), swaps.command_latency());
        let ratio = |field: fn(&LatencySummary) -> f64| {
            b.as_ref().map_or(f64::NAN, field) / a.as_ref().map_or(f64::NAN, field)
        };
        println!("ratio swaps/no-swaps at p50_us: {:.2}", ratio(|l| l.p50_us));
        println!("ratio swaps/no-swaps at p99_us: {:.2}", ratio(|l| l.p99_us));
        let mut to_active = LatencyMeter::new();
        let mut outcomes = std::collections::BTreeMap::<String, u32>::new();
        for s in swaps.summary["swaps"].as_array().into_iter().flatten() {
            *outcomes
                .entry(s["outcome"].as_str().unwrap_or("?").to_owned())
                .or_default() += 1;
            if let Some(t) = s["request_to_active_s"].as_f64() {
                // NaN and negative times count as 0, as an integer cast would.
                to_active.record(Duration::try_from_secs_f64(t.max(0.0)).unwrap_or(Duration::MAX));
            }
        }
        let ms = |field: fn(&LatencySummary) -> f64| {
            to_active.summary().as_ref().map_or(0.0, field) / 1e3
        };
        println!(
            "swap-abs to active: {} swaps, p50 {:.1} ms  p90 {:.1} ms  max {:.1} ms; outcomes {:?}",
            to_active.samples(),
            ms(|l| l.p50_us),
            ms(|l| l.p90_us),
            ms(|l| l.max_us),
            outcomes
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn phase(summary: serde_json::Value) -> SwapPhase {
        SwapPhase {
            name: "swaps",
            summary,
            swaps_requested: 0,
            trips_reset: 0,
        }
    }

    #[test]
    fn the_runs_command_latency_is_read_from_its_summary() {
        let summary = serde_json::json!({
            "deadline_misses": 2,
            "command_latency": {
                "samples": 10, "never_arrived": 1, "p50_us": 50.0, "p90_us": 90.0,
                "p99_us": 99.0, "p999_us": 99.9, "max_us": 120.0
            }
        });
        let latency = phase(summary)
            .command_latency()
            .expect("the summary has a command latency");
        assert_eq!(latency.samples, 10);
        assert_eq!(latency.p99_us, 99.0);
        assert_eq!(phase(serde_json::json!({})).command_latency(), None);
    }
}
