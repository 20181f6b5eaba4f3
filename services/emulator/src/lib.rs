//! The emulator process: the 1 kHz emulation law between the sensor frames
//! and the actuator commands.
//!
//! This is the isolated 1 kHz path. Per frame it runs
//! [`EmulatorCore::step`] (no allocation, no locks, no I/O besides the two
//! zero-copy sends and a heartbeat) and publishes the command on the one
//! publisher slot the actuator topic allows. It waits for nothing but the
//! frames of the process that owns the tick.
//!
//! With `--session-runs` it stays up across runs and steps idle frames too
//! (it holds the corner between runs); at run N's first frame it switches
//! to that run's configuration keeping its emulated state
//! ([`EmulatorCore::reconfigure`]), or, for a run with `corner = "reset"`,
//! starts the law afresh from that frame as a new process does. The
//! session's protocol: the book's `docs/src/architecture.md`, "Sessions".

use rig_msgs::topics::{ACTUATOR, EMULATOR, RUN_CONTROL, SENSOR};

use rig_config::RigConfig;
use rig_config::scenario::ScenarioError;
use rig_model::cores::EmulatorCore;
use rig_msgs::{
    ActuatorCommand, EmulatorState, RunControl, SensorFrame, process_state, role, run_command,
    status,
};
use rig_node::ipc::{Connect, IpcError, Receiver, Sender, connect_all};
use rig_node::process::{FrameStats, Heartbeats, ProcessArgs, StopFlag, is_idle_frame};
use rig_node::session::{self, BeatTimer, Corner, IDLE_BEAT_PERIOD};

#[derive(Debug, thiserror::Error)]
pub enum EmulatorError {
    #[error(transparent)]
    Input(#[from] ScenarioError),
    #[error(transparent)]
    Ipc(#[from] IpcError),
}

/// Runs until the run-complete frame or a stop signal (with
/// `--session-runs`: until the session's STOP or a stop signal).
pub fn run(args: &ProcessArgs, stop: &StopFlag) -> Result<FrameStats, EmulatorError> {
    let (config, _scenario) = args.load()?;
    let node = args.ipc().node("emulator")?;
    let session = args.session_runs.is_some();
    let ports = Ports {
        // A small buffer: a late emulator integrates every frame it still
        // has, and the oldest beyond that are overwritten, never blocking
        // the plant.
        sensor: Receiver::<SensorFrame>::open(&node, SENSOR, 16)?.with_wait(args.wait()),
        actuator: Sender::<ActuatorCommand>::open(&node, ACTUATOR)?,
        state: Sender::<EmulatorState>::open(&node, EMULATOR)?,
        control: session
            .then(|| Receiver::<RunControl>::open_unwoken(&node, RUN_CONTROL, 16))
            .transpose()?,
    };
    let mut heartbeats = Heartbeats::open(&node, role::EMULATOR)?.every(args.beat_every_ticks());
    let mut emulator = Emulator::new(config, session);
    loop {
        if stop.raised() {
            return Ok(emulator.stopped(&mut heartbeats)?);
        }
        if let Some(control) = &ports.control
            && emulator.on_control(args, control, &mut heartbeats)? == Go::Down
        {
            return Ok(emulator.stats);
        }
        if !ports.sensor.wait(IDLE_BEAT_PERIOD)? {
            if emulator.running.is_none() {
                // Connected before the run's first tick, not at it (`Connect`).
                connect_all(&[&ports, &heartbeats])?;
            }
            emulator.beat_waiting(&mut heartbeats)?;
            continue;
        }
        while let Some(frame) = ports.sensor.try_receive()? {
            if emulator.on_frame(&frame, &ports, &mut heartbeats)? == Go::Down {
                return Ok(emulator.stats);
            }
        }
    }
}

struct Ports {
    sensor: Receiver<SensorFrame>,
    actuator: Sender<ActuatorCommand>,
    state: Sender<EmulatorState>,
    /// A session's run control.
    control: Option<Receiver<RunControl>>,
}

impl Connect for Ports {
    fn connect(&self) -> Result<(), IpcError> {
        connect_all(&[&self.sensor, &self.actuator, &self.state])?;
        self.control.as_ref().map_or(Ok(()), Connect::connect)
    }
}

/// A run as PREPARE loaded it.
struct Prepared {
    run: u16,
    config: Box<RigConfig>,
    corner: Corner,
}

/// Whether the process goes on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Go {
    On,
    Down,
}

/// The emulator between frames: its law's state, the run it is in, and
/// what its beats say.
///
/// A single run is a session of one run, prepared from the start: READY
/// until its first frame, and over at its run-complete frame. A session
/// steps every frame, idle ones too (it holds the corner between runs),
/// takes run N's configuration at its first frame keeping the emulated
/// state ([`EmulatorCore::reconfigure`]) and goes idle at its end.
struct Emulator {
    config: RigConfig,
    core: Option<EmulatorCore>,
    /// The run PREPARE loaded, for its first frame.
    prepared: Option<Prepared>,
    /// The run in progress, and its last tick handled.
    running: Option<u16>,
    last_tick: Option<u64>,
    /// The run's (the last run's, between runs).
    stats: FrameStats,
    /// What the beats say between runs, of which tick, and when the next.
    state: u8,
    beat_at: (u64, f64),
    timer: BeatTimer,
    /// A session: it goes on after a run-complete frame.
    session: bool,
}

impl Emulator {
    /// With `config`: a single run's, or a session's until its first run.
    fn new(config: RigConfig, session: bool) -> Self {
        let (state, prepared) = if session {
            (process_state::IDLE, None)
        } else {
            let run = Prepared {
                run: 0,
                config: Box::new(config.clone()),
                corner: Corner::Carried,
            };
            (process_state::READY, Some(run))
        };
        Emulator {
            config,
            core: None,
            prepared,
            running: None,
            last_tick: None,
            stats: FrameStats::default(),
            state,
            beat_at: (0, 0.0),
            timer: BeatTimer::default(),
            session,
        }
    }

    /// The session's run control: PREPARE loads a run, STOP between runs
    /// (`down`, run 0) ends the session; a run's own STOP is the tick
    /// owner's to act on.
    fn on_control(
        &mut self,
        args: &ProcessArgs,
        control: &Receiver<RunControl>,
        heartbeats: &mut Heartbeats,
    ) -> Result<Go, EmulatorError> {
        while let Some(c) = control.try_receive()? {
            match c.command {
                run_command::PREPARE => self.prepare(args, c.run, heartbeats),
                run_command::STOP if self.running.is_none() && c.run == 0 => {
                    let (tick, time_s) = self.beat_at;
                    let lost = self.waiting_lost();
                    heartbeats.beat(tick, time_s, process_state::DONE, lost, 0)?;
                    return Ok(Go::Down);
                }
                _ => {}
            }
        }
        Ok(Go::On)
    }

    /// PREPARE(`run`): its configuration for its first frame; the beats
    /// say READY, or FAILED if it does not load, at once.
    fn prepare(&mut self, args: &ProcessArgs, run: u16, heartbeats: &mut Heartbeats) {
        heartbeats.set_run(run);
        let (loaded, state) = session::prepared(run, args.load_run(run));
        self.prepared = loaded.map(|input| Prepared {
            run,
            config: Box::new(input.config),
            corner: input.corner,
        });
        self.state = state;
        self.timer = BeatTimer::default();
    }

    /// No frame came: waiting, not hung. In a run its last beat again (its
    /// last tick), between runs what it says.
    fn beat_waiting(&mut self, heartbeats: &mut Heartbeats) -> Result<(), IpcError> {
        if self.running.is_some() {
            heartbeats.beat_again()
        } else {
            self.beat_if_due(heartbeats)
        }
    }

    fn beat_if_due(&mut self, heartbeats: &mut Heartbeats) -> Result<(), IpcError> {
        if self.timer.due() {
            let (tick, time_s) = self.beat_at;
            let lost = self.waiting_lost();
            heartbeats.beat(tick, time_s, self.state, lost, 0)?;
        }
        Ok(())
    }

    /// The lost frames the beats outside a run's frames say: those of the
    /// run they name, none for one only prepared (READY, FAILED), else the
    /// run's (between runs, the last one's).
    fn waiting_lost(&self) -> u64 {
        match self.state {
            process_state::READY | process_state::FAILED => 0,
            _ => self.stats.lost_frames,
        }
    }

    /// A stop signal: a session says DONE (a single run's last beat stands).
    fn stopped(&mut self, heartbeats: &mut Heartbeats) -> Result<FrameStats, IpcError> {
        if self.session {
            let (tick, time_s) = self.beat_at;
            let lost = self.waiting_lost();
            heartbeats.beat(tick, time_s, process_state::DONE, lost, 0)?;
        }
        Ok(self.stats)
    }

    /// One frame: a run's end, an idle frame, or a run's frame.
    fn on_frame(
        &mut self,
        frame: &SensorFrame,
        ports: &Ports,
        heartbeats: &mut Heartbeats,
    ) -> Result<Go, EmulatorError> {
        if frame.status & status::RUN_COMPLETE != 0 {
            return self.run_complete(frame, heartbeats);
        }
        let idle = is_idle_frame(frame);
        if !idle && self.running.is_none() {
            self.begin_run(frame.tick);
        }
        self.step(frame, ports)?;
        if idle {
            if self.state == process_state::IDLE {
                self.beat_at = (frame.tick, frame.time_s);
            }
            self.beat_if_due(heartbeats)?;
            return Ok(Go::On);
        }
        if let Some(last) = self.last_tick
            && frame.tick > last + 1
        {
            self.stats.lost_frames += frame.tick - last - 1;
        }
        self.last_tick = Some(frame.tick);
        self.stats.ticks += 1;
        let lost = self.stats.lost_frames;
        heartbeats.beat(frame.tick, frame.time_s, process_state::RUNNING, lost, 0)?;
        Ok(Go::On)
    }

    /// The run's end: not stepped (the tick owner applies nothing after
    /// it). A single run is over; a session idles.
    fn run_complete(
        &mut self,
        frame: &SensorFrame,
        heartbeats: &mut Heartbeats,
    ) -> Result<Go, EmulatorError> {
        let lost = self.stats.lost_frames;
        heartbeats.beat(frame.tick, frame.time_s, process_state::DONE, lost, 0)?;
        if !self.session {
            return Ok(Go::Down);
        }
        self.beat_at = (frame.tick, frame.time_s);
        self.running = None;
        self.last_tick = None;
        self.state = process_state::IDLE;
        self.timer = BeatTimer::default();
        Ok(Go::On)
    }

    /// A run's first frame (`tick`): its configuration, the state kept;
    /// a reset run's law starts from that frame, as a new process's does.
    fn begin_run(&mut self, tick: u64) {
        match self.prepared.take() {
            Some(Prepared {
                run,
                config,
                corner,
            }) => {
                self.config = *config;
                match (&mut self.core, corner) {
                    (Some(core), Corner::Carried) => core.reconfigure(&self.config),
                    (_, Corner::Reset) => self.core = None,
                    (None, Corner::Carried) => {}
                }
                self.running = Some(run);
            }
            None => {
                tracing::error!(
                    tick,
                    "a run's frame without PREPARE: on the configuration in use"
                );
                self.running = Some(0);
            }
        }
        self.state = process_state::RUNNING;
        self.stats = FrameStats::default();
    }

    /// One frame through the law: the state, then the command.
    fn step(&mut self, frame: &SensorFrame, ports: &Ports) -> Result<(), EmulatorError> {
        // While the I/O side holds the actuator in its safe state, the
        // emulated mass follows the measured plate, so that leaving the safe
        // state (after a reset) starts from where the rig is, without a jump.
        if frame.status & status::SAFE_STATE != 0 {
            self.core = Some(EmulatorCore::new(&self.config, frame));
        }
        let config = &self.config;
        let core = self
            .core
            .get_or_insert_with(|| EmulatorCore::new(config, frame));
        let (command, emulated) = core.step(frame);
        // State first, command last: the command is what ends the tick for
        // its readers, so everything of the tick is out before it.
        ports.state.send(emulated)?;
        ports.actuator.send(command)?;
        Ok(())
    }
}
