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
use hdrhistogram::Histogram;

pub struct SwapPhase {
    pub name: &'static str,
    pub summary: serde_json::Value,
    pub swaps_requested: u32,
    pub trips_reset: u32,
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
        let l = &p.summary["command_latency"];
        println!(
            "{:<8} ticks {:>6}  command latency p50 {:>7.1} us  p90 {:>7.1} us  p99 {:>8.1} us  p99.9 {:>8.1} us  max {:>9.1} us  deadline misses {}  swaps {}  trips reset {}",
            p.name,
            l["samples"].as_u64().unwrap_or(0),
            l["p50_us"].as_f64().unwrap_or(f64::NAN),
            l["p90_us"].as_f64().unwrap_or(f64::NAN),
            l["p99_us"].as_f64().unwrap_or(f64::NAN),
            l["p999_us"].as_f64().unwrap_or(f64::NAN),
            l["max_us"].as_f64().unwrap_or(f64::NAN),
            p.summary["deadline_misses"],
            p.swaps_requested,
            p.trips_reset,
        );
    }
    if let [none, swaps] = phases {
        for q in ["p50_us", "p99_us"] {
            let a = none.summary["command_latency"][q]
                .as_f64()
                .unwrap_or(f64::NAN);
            let b = swaps.summary["command_latency"][q]
                .as_f64()
                .unwrap_or(f64::NAN);
            println!("ratio swaps/no-swaps at {q}: {:.2}", b / a);
        }
        let mut h = Histogram::<u64>::new(3)?;
        let mut outcomes = std::collections::BTreeMap::<String, u32>::new();
        for s in swaps.summary["swaps"].as_array().into_iter().flatten() {
            *outcomes
                .entry(s["outcome"].as_str().unwrap_or("?").to_owned())
                .or_default() += 1;
            if let Some(t) = s["request_to_active_s"].as_f64() {
                h.record((t * 1e6) as u64)?;
            }
        }
        println!(
            "swap-abs to active: {} swaps, p50 {:.1} ms  p90 {:.1} ms  max {:.1} ms; outcomes {:?}",
            h.len(),
            h.value_at_quantile(0.5) as f64 / 1e3,
            h.value_at_quantile(0.9) as f64 / 1e3,
            h.max() as f64 / 1e3,
            outcomes
        );
    }
    Ok(())
}
