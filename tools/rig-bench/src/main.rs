use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use rig_bench::{clean, drive, echo, process_args, spawn};
use rig_node::ipc::IpcSettings;

mod fsync;
mod gateway;

/// Benchmarks of the rigstack process set.
#[derive(Debug, Parser)]
#[command(name = "rig-bench", version)]
struct Cli {
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Debug, Subcommand)]
enum Cmd {
    /// Tick-to-command latency of rig-emulator in realtime, next to a raw
    /// iceoryx2 event ping-pong baseline measured in the same run.
    Latency {
        /// Seconds of each phase.
        #[arg(long, default_value_t = 60.0)]
        seconds: f64,
        #[arg(long, default_value = "config/rig.toml")]
        config: PathBuf,
        #[arg(long, default_value = "config/scenarios/velocity-mode-settle.toml")]
        scenario: PathBuf,
    },
    /// Tick-to-command latency of a realtime supervised run with N hot swaps
    /// of the ABS controller, next to the same run without swaps; and the
    /// time from each `swap-abs` until the new controller is active.
    Swaps {
        #[arg(long, default_value_t = 100)]
        swaps: u32,
        #[arg(long, default_value = "config/scenarios/swap-bench.toml")]
        scenario: PathBuf,
        #[arg(long, default_value = "out/swap-bench")]
        out: PathBuf,
    },
    /// Lockstep through processes: a raw iceoryx2 skeleton of the set's
    /// topology under each waiting strategy, the real set on a scenario,
    /// their ratio, and the throughput of N set runs at once.
    Lockstep {
        /// Ticks of each skeleton run.
        #[arg(long, default_value_t = 20_000)]
        ticks: u64,
        /// Skeleton runs per strategy (the median is reported).
        #[arg(long, default_value_t = 3)]
        repeats: usize,
        /// `rig test` runs of the set (the median is reported).
        #[arg(long, default_value_t = 5)]
        set_runs: usize,
        #[arg(long, default_value = "config/scenarios/abs-stop.toml")]
        scenario: PathBuf,
        #[arg(long, default_value = "out/bench-lockstep")]
        out: PathBuf,
        /// Parallel set runs to measure throughput at (comma-separated; 0
        /// or empty: none).
        #[arg(long, value_delimiter = ',', default_value = "1,2,4")]
        jobs: Vec<usize>,
        /// Runs each parallel job makes one after another.
        #[arg(long, default_value_t = 4)]
        runs_per_job: usize,
        /// The skeleton's waiting strategies (comma-separated).
        #[arg(
            long,
            value_enum,
            value_delimiter = ',',
            default_value = "block,spin,spin-no-notify"
        )]
        strategies: Vec<rig_bench::lockstep::Strategy>,
    },
    /// Campaign throughput of `rig` binaries side by side: the campaign run
    /// by each in turn (A B A B ...), runs per minute, median and range.
    Campaign {
        /// A binary to compare, LABEL=PATH (repeatable; the first is the
        /// base of the ratio), e.g. --rig main=../bench-main/target/release/rig.
        #[arg(long = "rig", value_name = "LABEL=PATH", required = true, value_parser = parse_labelled)]
        binaries: Vec<(String, PathBuf)>,
        #[arg(long, default_value = "config/campaigns/abs-regression.toml")]
        campaign: PathBuf,
        #[arg(long, default_value_t = 2)]
        jobs: usize,
        /// Campaigns per binary.
        #[arg(long, default_value_t = 5)]
        reps: usize,
        #[arg(long, default_value = "out/bench-campaign")]
        out: PathBuf,
    },
    /// A session's supervisor memory over many lockstep runs: `rig up`, `rig
    /// ctl run SCENARIO` N times, its VmRSS after the first run and every
    /// so many.
    SessionMemory {
        #[arg(long, default_value = "target/release/rig")]
        rig: PathBuf,
        #[arg(long, default_value = "config/scenarios/abs-stop.toml")]
        scenario: PathBuf,
        #[arg(long, default_value_t = 1000)]
        runs: usize,
        #[arg(long, default_value_t = 100)]
        every: usize,
        #[arg(long, default_value = "out/bench-session-memory")]
        out: PathBuf,
    },
    /// The zenoh gateway at 1 kHz: its CPU per second and the latency from
    /// the tick owner's publish to a zenoh subscriber in another network
    /// namespace, next to a local iceoryx2 subscriber's in the same run.
    Gateway {
        #[arg(long, default_value_t = 20.0)]
        seconds: f64,
        #[arg(long, default_value = "config/rig.toml")]
        config: PathBuf,
        #[arg(long, default_value = "config/scenarios/swap-bench.toml")]
        scenario: PathBuf,
        /// A Python with `eclipse-zenoh` (the tests' venv).
        #[arg(long, default_value = "target/py/bin/python")]
        python: PathBuf,
        #[arg(long, default_value = "out/bench-gateway")]
        out: PathBuf,
    },
    /// What fsync costs where the rig writes files, beside the 1 ms tick:
    /// the logger's chunk flush with and without `sync_data`, summary.json
    /// written atomically against a plain write, a runs.jsonl line
    /// appended with and without `sync_data`.
    Fsync {
        /// A directory on the disk the runs write to (removed after).
        #[arg(long, default_value = "out/bench-fsync")]
        dir: PathBuf,
        #[arg(long, default_value_t = 400)]
        chunks: usize,
        /// A chunk's size: a realtime run writes ~12 MB per simulated
        /// minute, ~40 kB per 200 ms chunk.
        #[arg(long, default_value_t = 40_000)]
        chunk_bytes: usize,
        /// Between two chunks, ms.
        #[arg(long, default_value_t = 20)]
        interval_ms: u64,
        /// summary.json writes and runs.jsonl appends of each kind.
        #[arg(long, default_value_t = 200)]
        summaries: usize,
    },
    /// Merges recording parts into one recording, as `rig test` does after
    /// a run: tools/bench-post-run.sh measures this step's memory and time.
    Merge {
        /// The parts, in order (a whole recording is one part).
        parts: Vec<PathBuf>,
        #[arg(long)]
        out: PathBuf,
    },
    /// The gateway benchmark's local iceoryx2 reader (started by `gateway`).
    #[command(hide = true)]
    GatewayProbe {
        #[arg(long)]
        ipc_prefix: String,
        #[arg(long)]
        ipc_root: String,
        #[arg(long)]
        out: PathBuf,
    },
    /// A process of the lockstep skeleton (started by `lockstep`).
    #[command(hide = true)]
    SkeletonPeer {
        #[arg(long, value_enum)]
        part: rig_bench::lockstep::Part,
        #[arg(long, value_enum)]
        strategy: rig_bench::lockstep::Strategy,
        #[arg(long)]
        ipc_prefix: String,
        #[arg(long)]
        ipc_root: String,
    },
    /// The baseline's peer (started by `latency`).
    Echo {
        #[arg(long)]
        ipc_prefix: String,
        #[arg(long)]
        ipc_root: String,
    },
}

fn parse_labelled(s: &str) -> Result<(String, PathBuf), String> {
    match s.split_once('=') {
        Some((label, path)) if !label.is_empty() && !path.is_empty() => {
            Ok((label.to_owned(), PathBuf::from(path)))
        }
        _ => Err(format!(
            "{s}: expected LABEL=PATH, e.g. main=../bench-main/target/release/rig"
        )),
    }
}

fn main() -> Result<()> {
    match Cli::parse().command {
        Cmd::Merge { parts, out } => {
            let report = rig_recording::merge_segments(&parts, &out)
                .with_context(|| format!("merging into {}", out.display()))?;
            println!("{} messages from {} parts", report.messages, report.parts);
            Ok(())
        }
        Cmd::Campaign {
            binaries,
            campaign,
            jobs,
            reps,
            out,
        } => rig_bench::campaign::throughput(&rig_bench::campaign::ThroughputOptions {
            binaries,
            campaign,
            jobs,
            reps,
            out,
        }),
        Cmd::SessionMemory {
            rig,
            scenario,
            runs,
            every,
            out,
        } => rig_bench::campaign::session_memory(&rig_bench::campaign::MemoryOptions {
            rig,
            scenario,
            runs,
            every,
            out,
        }),
        Cmd::Fsync {
            dir,
            chunks,
            chunk_bytes,
            interval_ms,
            summaries,
        } => fsync::report(&fsync::Options {
            dir,
            chunks,
            chunk_bytes,
            interval: Duration::from_millis(interval_ms),
            summaries,
        }),
        Cmd::Gateway {
            seconds,
            config,
            scenario,
            python,
            out,
        } => gateway::report(&gateway::Options {
            seconds,
            config,
            scenario,
            python,
            out,
        }),
        Cmd::GatewayProbe {
            ipc_prefix,
            ipc_root,
            out,
        } => gateway::probe(
            &IpcSettings {
                prefix: ipc_prefix,
                root: ipc_root,
            },
            &out,
        ),
        Cmd::Lockstep {
            ticks,
            repeats,
            set_runs,
            scenario,
            out,
            jobs,
            runs_per_job,
            strategies,
        } => rig_bench::lockstep::report(&rig_bench::lockstep::Options {
            strategies,
            ticks,
            repeats,
            set_runs,
            scenario,
            out,
            jobs: jobs.into_iter().filter(|&j| j > 0).collect(),
            runs_per_job,
        }),
        Cmd::SkeletonPeer {
            part,
            strategy,
            ipc_prefix,
            ipc_root,
        } => rig_bench::lockstep::peer(
            &IpcSettings {
                prefix: ipc_prefix,
                root: ipc_root,
            },
            part,
            strategy,
        ),
        Cmd::Swaps {
            swaps,
            scenario,
            out,
        } => {
            let exe = std::env::current_exe().context("locating rig-bench")?;
            let rig = exe
                .parent()
                .context("rig-bench has no directory")?
                .join("rig");
            let mut phases = Vec::new();
            for (name, n) in [("no-swaps", 0), ("swaps", swaps)] {
                let phase = rig_bench::swaps::phase(name, &rig, &scenario, &out.join(name), n)?;
                phases.push(phase);
            }
            rig_bench::swaps::report(&phases)
        }
        Cmd::Echo {
            ipc_prefix,
            ipc_root,
        } => echo(&IpcSettings {
            prefix: ipc_prefix,
            root: ipc_root,
        }),
        Cmd::Latency {
            seconds,
            config,
            scenario,
        } => {
            let exe = std::env::current_exe().context("locating rig-bench")?;
            let bin_dir = exe
                .parent()
                .context("rig-bench has no directory")?
                .to_path_buf();
            let pid = std::process::id();
            let mut phases = Vec::new();
            for (name, binary) in [
                ("baseline", exe.clone()),
                ("emulator", bin_dir.join("rig-emulator")),
            ] {
                let ipc = IpcSettings {
                    prefix: format!("rb{pid}{name}_"),
                    root: format!("/tmp/rb{pid}{name}/"),
                };
                let process = process_args(config.clone(), scenario.clone(), &ipc);
                let args: Vec<String> = if name == "baseline" {
                    vec![
                        "echo".into(),
                        "--ipc-prefix".into(),
                        ipc.prefix.clone(),
                        "--ipc-root".into(),
                        ipc.root.clone(),
                    ]
                } else {
                    process.to_args()
                };
                let mut peer = spawn(&binary, &args)?;
                let phase = drive(name, &ipc, &process, seconds, &mut peer);
                std::thread::sleep(Duration::from_millis(100));
                let _ = peer.kill();
                let _ = peer.wait();
                clean(&ipc);
                let phase = phase?;
                println!("{}", phase.report());
                phases.push(phase);
            }
            let (base, emu) = (phases[0].summary(), phases[1].summary());
            for (q, ratio) in [
                (0.5, emu.p50_us / base.p50_us),
                (0.99, emu.p99_us / base.p99_us),
            ] {
                println!("ratio emulator/baseline at p{}: {ratio:.2}", q * 100.0);
            }
            Ok(())
        }
    }
}
