//! The rig configuration: typed, loaded from TOML, validated before anything moves.
//!
//! Every key is required, unknown keys are rejected, and every number is checked
//! for finiteness and sign. Errors name the dotted key and, where the value came
//! from a file, the file and line. Values given on the command line as
//! `--set KEY=VALUE` replace keys of the file and are validated the same way.

pub mod scenario;

use std::fmt;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use thiserror::Error;

/// The longest I/O latency the emulation's fixed delay line holds, samples.
pub const MAX_IO_LATENCY_SAMPLES: u32 = 63;

/// The complete rig configuration (`config/rig.toml`).
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RigConfig {
    pub physics: Physics,
    pub emulation: Emulation,
    pub corner: Corner,
    pub drive: Drive,
    pub vehicle: Vehicle,
    pub wheel: Wheel,
    pub tire: Tire,
    pub brake: Brake,
    pub drum: Drum,
    pub abs: Abs,
}

#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Physics {
    pub gravity_m_per_s2: f64,
}

/// Which reference the emulation hands to the drive.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Deserialize, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum ReferenceMode {
    /// Z*' to the drive's PI velocity loop, eq. (11). Stable (Table 1).
    Velocity,
    /// Z* to the drive's P position loop over the PI velocity loop, eq. (5).
    /// Unstable for every gain in range (Table 1, Fig. 8).
    Position,
}

impl ReferenceMode {
    pub const ALL: [ReferenceMode; 2] = [ReferenceMode::Velocity, ReferenceMode::Position];

    pub fn as_str(self) -> &'static str {
        match self {
            ReferenceMode::Velocity => "velocity",
            ReferenceMode::Position => "position",
        }
    }
}

impl fmt::Display for ReferenceMode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// The emulated sprung mass and the sampled loop that integrates it.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Emulation {
    pub sprung_mass_kg: f64,
    pub rate_hz: f64,
    pub io_latency_samples: u32,
    pub reference_mode: ReferenceMode,
    pub load_transfer: bool,
}

/// The real hardware on the drum: adapter plate, suspension, unsprung mass, tire.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Corner {
    pub adapter_plate_mass_kg: f64,
    pub unsprung_mass_kg: f64,
    pub suspension_stiffness_n_per_m: f64,
    pub suspension_damping_n_s_per_m: f64,
    pub tire_stiffness_n_per_m: f64,
    pub tire_damping_n_s_per_m: f64,
}

/// The linear actuator's drive: cascaded loops and hard limits.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Drive {
    /// Position loop gain K_PP, 1/s.
    pub kpp: f64,
    /// Velocity loop proportional gain K_PV, N s/m.
    pub kpv: f64,
    /// Velocity loop integral gain K_IV, N/(m s).
    pub kiv: f64,
    pub velocity_loop_rate_hz: f64,
    pub force_lag_s: f64,
    pub force_limit_n: f64,
    pub velocity_limit_m_per_s: f64,
    pub stroke_limit_m: f64,
}

/// The vehicle whose load transfer the corner feels, eq. (16).
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Vehicle {
    pub mass_kg: f64,
    pub cg_height_m: f64,
    pub wheelbase_m: f64,
}

/// Wheel and tire rotation.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Wheel {
    pub inertia_kg_m2: f64,
    pub rolling_radius_m: f64,
    /// Longitudinal relaxation length sigma of the slip state, m.
    pub relaxation_length_m: f64,
    /// Below this drum speed the slip state is frozen (the relaxation
    /// equation loses meaning at standstill), m/s.
    pub slip_freeze_speed_m_per_s: f64,
    /// Low-speed damping of the slip that makes the force, s/m, faded in
    /// below `low_speed_damping_below_m_per_s`.
    pub low_speed_damping_s_per_m: f64,
    pub low_speed_damping_below_m_per_s: f64,
}

/// Road surface, selecting one set of tire coefficients.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Deserialize, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Surface {
    Dry,
    Wet,
    Snow,
}

impl Surface {
    pub fn as_str(self) -> &'static str {
        match self {
            Surface::Dry => "dry",
            Surface::Wet => "wet",
            Surface::Snow => "snow",
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum TireModelKind {
    Burckhardt,
    MagicFormula,
}

/// Longitudinal tire force mu(slip) * F_z.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Tire {
    pub model: TireModelKind,
    pub surface: Surface,
    pub burckhardt: PerSurface<Burckhardt>,
    pub magic_formula: PerSurface<MagicFormula>,
}

#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct PerSurface<T> {
    pub dry: T,
    pub wet: T,
    pub snow: T,
}

impl<T> PerSurface<T> {
    pub fn get(&self, surface: Surface) -> &T {
        match surface {
            Surface::Dry => &self.dry,
            Surface::Wet => &self.wet,
            Surface::Snow => &self.snow,
        }
    }
}

/// mu(s) = c1 (1 - exp(-c2 s)) - c3 s.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Burckhardt {
    pub c1: f64,
    pub c2: f64,
    pub c3: f64,
}

/// mu(s) = D sin(C atan(B s - E (B s - atan(B s)))).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct MagicFormula {
    pub b: f64,
    pub c: f64,
    pub d: f64,
    pub e: f64,
}

/// Brake hydraulics behind the ABS modulator.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Brake {
    pub torque_gain_n_m_per_bar: f64,
    pub max_pressure_bar: f64,
    pub build_rate_bar_per_s: f64,
    pub dump_rate_bar_per_s: f64,
    pub line_lag_s: f64,
}

/// What vehicle mass the dynamometer emulates on the drum.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum DrumMass {
    /// The corner's static tire load over g, (M_sprung + M_US): a locked
    /// wheel then decelerates at mu g, as the whole car would.
    StaticLoad,
    /// vehicle.mass_kg / 4.
    QuarterVehicle,
    /// drum.fixed_mass_kg.
    Fixed,
}

#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Drum {
    pub emulated_mass: DrumMass,
    pub fixed_mass_kg: f64,
    pub radius_m: f64,
    /// Low-pass time constant of the drum deceleration estimate used for
    /// load transfer, s.
    pub decel_filter_s: f64,
}

/// ABS controllers' tuning.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Abs {
    /// Below this drum speed ABS stops modulating and passes the driver's
    /// pressure through, m/s.
    pub cutoff_speed_m_per_s: f64,
    /// Low-pass time constant of the wheel acceleration estimate, s.
    pub accel_filter_s: f64,
    pub rule_based: RuleBasedAbs,
    pub slip_regulator: SlipRegulatorAbs,
}

#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RuleBasedAbs {
    /// -a: wheel deceleration that stops the pressure build, g.
    pub decel_threshold_g: f64,
    /// +a: wheel acceleration that marks recovery, g.
    pub accel_threshold_g: f64,
    /// +A: wheel acceleration so large that the pressure is rebuilt at once, g.
    pub large_accel_threshold_g: f64,
    pub slip_threshold: f64,
    /// Slip below which a recovering wheel gets pressure again.
    pub reapply_slip: f64,
    /// Stepped re-apply: build pulse and hold pause, s.
    pub reapply_build_s: f64,
    pub reapply_hold_s: f64,
    /// Re-apply builds at once up to this fraction of the pressure at which
    /// the wheel last began to slip, then in steps.
    pub fast_reapply_fraction: f64,
}

#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct SlipRegulatorAbs {
    pub target_slip: f64,
    pub kp_bar: f64,
    pub ki_bar_per_s: f64,
    /// Pressure error inside which the valves hold, bar.
    pub deadband_bar: f64,
}

/// Where a configuration value came from, for error messages.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Origin {
    File { path: PathBuf, line: Option<usize> },
    Override(String),
}

impl fmt::Display for Origin {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Origin::File {
                path,
                line: Some(line),
            } => write!(f, "{}:{line}", path.display()),
            Origin::File { path, line: None } => write!(f, "{}", path.display()),
            Origin::Override(arg) => write!(f, "{arg}"),
        }
    }
}

#[derive(Debug, Error)]
pub enum ConfigError {
    #[error("cannot read config file {path}: {source}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    /// Syntax, missing key, wrong type or unknown key; toml's message names the
    /// key and shows the line.
    #[error("invalid config file {path}: {message}")]
    Parse { path: PathBuf, message: String },
    #[error("invalid override {arg}: {reason}")]
    Override { arg: String, reason: String },
    #[error("invalid config value `{key}` = {value} ({origin}): {reason}")]
    Invalid {
        key: String,
        value: String,
        origin: Origin,
        reason: String,
    },
}

/// A value check that failed, before it is tied to a file location.
#[derive(Debug, Clone, PartialEq)]
pub struct Violation {
    pub key: String,
    pub value: String,
    pub reason: String,
}

/// A `--set KEY=VALUE` override. KEY is the dotted TOML path.
#[derive(Debug, Clone, PartialEq)]
pub struct Override {
    pub key: String,
    pub value: toml::Value,
    raw: String,
    /// Where it was given: `--set` or a scenario's `[rig]` table.
    source: String,
}

impl Override {
    /// Parses `KEY=VALUE`. VALUE is read as a TOML value (`1.2e6`, `true`,
    /// `"wet"`); anything that is not one is taken as a bare string (`wet`).
    pub fn parse(arg: &str) -> Result<Self, ConfigError> {
        let bad = |reason: &str| ConfigError::Override {
            arg: arg.to_owned(),
            reason: reason.to_owned(),
        };
        let (key, value) = arg
            .split_once('=')
            .ok_or_else(|| bad("expected KEY=VALUE"))?;
        let key = key.trim();
        if key.is_empty() || key.split('.').any(str::is_empty) {
            return Err(bad("KEY must be a dotted path such as drive.kpv"));
        }
        let value = value.trim();
        let value = match toml::from_str::<toml::Table>(&format!("v = {value}")) {
            Ok(mut table) => table
                .remove("v")
                .ok_or_else(|| bad("VALUE did not parse"))?,
            Err(_) => toml::Value::String(value.to_owned()),
        };
        Ok(Override {
            key: key.to_owned(),
            value,
            raw: arg.to_owned(),
            source: "--set".to_owned(),
        })
    }

    pub fn raw(&self) -> &str {
        &self.raw
    }

    /// Builds an override from a key and a number (for sweeps).
    pub fn number(key: &str, value: f64) -> Self {
        Self::value(key, toml::Value::Float(value))
    }

    /// Builds an override from a key and any TOML value (scenario settings).
    pub fn value(key: &str, value: toml::Value) -> Self {
        Override {
            key: key.to_owned(),
            raw: format!("{key}={value}"),
            value,
            source: "--set".to_owned(),
        }
    }

    /// Names where this override came from, for error messages.
    pub fn from_source(mut self, source: &str) -> Self {
        self.source = source.to_owned();
        self
    }

    /// `SOURCE KEY=VALUE`, as error messages show it.
    pub fn described(&self) -> String {
        format!("{} {}", self.source, self.raw)
    }
}

impl std::str::FromStr for Override {
    type Err = ConfigError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Override::parse(s)
    }
}

/// A configuration file, parsed once, to which overrides can be applied
/// repeatedly (a gain sweep re-validates every step).
#[derive(Debug, Clone)]
pub struct ConfigSource {
    path: PathBuf,
    text: String,
    table: toml::Table,
}

impl ConfigSource {
    pub fn read(path: impl AsRef<Path>) -> Result<Self, ConfigError> {
        let path = path.as_ref().to_path_buf();
        let text = std::fs::read_to_string(&path).map_err(|source| ConfigError::Read {
            path: path.clone(),
            source,
        })?;
        Self::from_text(path, text)
    }

    pub fn from_text(
        path: impl Into<PathBuf>,
        text: impl Into<String>,
    ) -> Result<Self, ConfigError> {
        let path = path.into();
        let text = text.into();
        let parse_error = |e: toml::de::Error| ConfigError::Parse {
            path: path.clone(),
            message: e.to_string(),
        };
        // Deserialize the typed struct straight from the text first: toml then
        // reports missing keys, wrong types and unknown keys with their line.
        toml::from_str::<RigConfig>(&text).map_err(parse_error)?;
        let table = toml::from_str::<toml::Table>(&text).map_err(parse_error)?;
        Ok(ConfigSource { path, text, table })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The validated configuration with the overrides applied in order.
    pub fn load(&self, overrides: &[Override]) -> Result<RigConfig, ConfigError> {
        let mut table = self.table.clone();
        for o in overrides {
            set_dotted(&mut table, o)?;
        }
        let config: RigConfig =
            table
                .try_into()
                .map_err(|e: toml::de::Error| ConfigError::Override {
                    arg: overrides
                        .iter()
                        .map(Override::described)
                        .collect::<Vec<_>>()
                        .join(", "),
                    reason: e.message().to_owned(),
                })?;
        if let Some(v) = config.violations().into_iter().next() {
            let origin = match overrides.iter().rev().find(|o| o.key == v.key) {
                Some(o) => Origin::Override(o.described()),
                None => Origin::File {
                    path: self.path.clone(),
                    line: line_of_key(&self.text, &v.key),
                },
            };
            return Err(ConfigError::Invalid {
                key: v.key,
                value: v.value,
                origin,
                reason: v.reason,
            });
        }
        Ok(config)
    }
}

/// Replaces the value at a dotted path. Only keys that the file already has can
/// be set: every key is required, so any other path is a typo.
fn set_dotted(table: &mut toml::Table, o: &Override) -> Result<(), ConfigError> {
    let bad = |reason: String| ConfigError::Override {
        arg: o.described(),
        reason,
    };
    let mut parts = o.key.split('.').peekable();
    let mut current = table;
    while let Some(part) = parts.next() {
        let Some(slot) = current.get_mut(part) else {
            return Err(bad(format!("unknown key `{}`", o.key)));
        };
        if parts.peek().is_none() {
            if slot.is_table() {
                return Err(bad(format!("`{}` is a table, not a value", o.key)));
            }
            // `--set drive.kpv=1200000` reads as an integer; keep float keys floats.
            *slot = match (&*slot, &o.value) {
                (toml::Value::Float(_), toml::Value::Integer(i)) => toml::Value::Float(*i as f64),
                _ => o.value.clone(),
            };
            return Ok(());
        }
        current = match slot {
            toml::Value::Table(t) => t,
            _ => return Err(bad(format!("`{part}` in `{}` is not a table", o.key))),
        };
    }
    Err(bad("empty key".to_owned()))
}

/// The 1-based line of a dotted key in the TOML text, from the parser's spans.
pub fn line_of_key(text: &str, dotted_key: &str) -> Option<usize> {
    use toml::de::{DeTable, DeValue};
    let root = DeTable::parse(text).ok()?;
    let mut table = root.get_ref();
    let mut parts = dotted_key.split('.').peekable();
    while let Some(part) = parts.next() {
        let (key, value) = table.get_key_value(part)?;
        if parts.peek().is_none() {
            let offset = key.span().start;
            return Some(text[..offset].matches('\n').count() + 1);
        }
        match value.get_ref() {
            DeValue::Table(inner) => table = inner,
            _ => return None,
        }
    }
    None
}

impl RigConfig {
    /// Reads and validates a config file, then applies overrides.
    pub fn load(path: impl AsRef<Path>, overrides: &[Override]) -> Result<Self, ConfigError> {
        ConfigSource::read(path)?.load(overrides)
    }

    /// Parses and validates TOML text (no file).
    pub fn from_toml_str(text: &str) -> Result<Self, ConfigError> {
        ConfigSource::from_text("<string>", text)?.load(&[])
    }

    /// Sprung mass minus adapter plate: the mass the actuator emulates, kg.
    pub fn emulated_mass_kg(&self) -> f64 {
        self.emulation.sprung_mass_kg - self.corner.adapter_plate_mass_kg
    }

    /// The vehicle mass the dynamometer puts on the drum, kg.
    pub fn drum_mass_kg(&self) -> f64 {
        match self.drum.emulated_mass {
            DrumMass::StaticLoad => self.emulation.sprung_mass_kg + self.corner.unsprung_mass_kg,
            DrumMass::QuarterVehicle => self.vehicle.mass_kg / 4.0,
            DrumMass::Fixed => self.drum.fixed_mass_kg,
        }
    }

    /// Emulation sample period, s.
    pub fn sample_period_s(&self) -> f64 {
        1.0 / self.emulation.rate_hz
    }

    /// Every value that would make the models meaningless, in key order.
    pub fn violations(&self) -> Vec<Violation> {
        let mut out = Vec::new();
        let mut check = |key: &str, value: f64, rule: Rule| {
            let reason = if !value.is_finite() {
                Some("must be a finite number".to_owned())
            } else {
                match rule {
                    Rule::Positive if value <= 0.0 => Some("must be greater than zero".to_owned()),
                    Rule::NonNegative if value < 0.0 => Some("must not be negative".to_owned()),
                    _ => None,
                }
            };
            if let Some(reason) = reason {
                out.push(Violation {
                    key: key.to_owned(),
                    value: value.to_string(),
                    reason,
                });
            }
        };
        use Rule::{Finite, NonNegative, Positive};
        check(
            "physics.gravity_m_per_s2",
            self.physics.gravity_m_per_s2,
            Positive,
        );
        check(
            "emulation.sprung_mass_kg",
            self.emulation.sprung_mass_kg,
            Positive,
        );
        check("emulation.rate_hz", self.emulation.rate_hz, Positive);
        let c = &self.corner;
        check(
            "corner.adapter_plate_mass_kg",
            c.adapter_plate_mass_kg,
            Positive,
        );
        check("corner.unsprung_mass_kg", c.unsprung_mass_kg, Positive);
        check(
            "corner.suspension_stiffness_n_per_m",
            c.suspension_stiffness_n_per_m,
            Positive,
        );
        check(
            "corner.suspension_damping_n_s_per_m",
            c.suspension_damping_n_s_per_m,
            NonNegative,
        );
        check(
            "corner.tire_stiffness_n_per_m",
            c.tire_stiffness_n_per_m,
            Positive,
        );
        check(
            "corner.tire_damping_n_s_per_m",
            c.tire_damping_n_s_per_m,
            NonNegative,
        );
        let d = &self.drive;
        check("drive.kpp", d.kpp, Positive);
        check("drive.kpv", d.kpv, Positive);
        check("drive.kiv", d.kiv, Positive);
        check(
            "drive.velocity_loop_rate_hz",
            d.velocity_loop_rate_hz,
            Positive,
        );
        check("drive.force_lag_s", d.force_lag_s, NonNegative);
        check("drive.force_limit_n", d.force_limit_n, Positive);
        check(
            "drive.velocity_limit_m_per_s",
            d.velocity_limit_m_per_s,
            Positive,
        );
        check("drive.stroke_limit_m", d.stroke_limit_m, Positive);
        let v = &self.vehicle;
        check("vehicle.mass_kg", v.mass_kg, Positive);
        check("vehicle.cg_height_m", v.cg_height_m, Positive);
        check("vehicle.wheelbase_m", v.wheelbase_m, Positive);
        let w = &self.wheel;
        check("wheel.inertia_kg_m2", w.inertia_kg_m2, Positive);
        check("wheel.rolling_radius_m", w.rolling_radius_m, Positive);
        check("wheel.relaxation_length_m", w.relaxation_length_m, Positive);
        check(
            "wheel.slip_freeze_speed_m_per_s",
            w.slip_freeze_speed_m_per_s,
            Positive,
        );
        for surface in [Surface::Dry, Surface::Wet, Surface::Snow] {
            let name = surface.as_str();
            let bk = self.tire.burckhardt.get(surface);
            check(&format!("tire.burckhardt.{name}.c1"), bk.c1, Positive);
            check(&format!("tire.burckhardt.{name}.c2"), bk.c2, Positive);
            check(&format!("tire.burckhardt.{name}.c3"), bk.c3, NonNegative);
            let mf = self.tire.magic_formula.get(surface);
            check(&format!("tire.magic_formula.{name}.b"), mf.b, Positive);
            check(&format!("tire.magic_formula.{name}.c"), mf.c, Positive);
            check(&format!("tire.magic_formula.{name}.d"), mf.d, Positive);
            // E bends the curve's tail and may take either sign.
            check(&format!("tire.magic_formula.{name}.e"), mf.e, Finite);
        }
        let b = &self.brake;
        check(
            "brake.torque_gain_n_m_per_bar",
            b.torque_gain_n_m_per_bar,
            Positive,
        );
        check("brake.max_pressure_bar", b.max_pressure_bar, Positive);
        check(
            "brake.build_rate_bar_per_s",
            b.build_rate_bar_per_s,
            Positive,
        );
        check("brake.dump_rate_bar_per_s", b.dump_rate_bar_per_s, Positive);
        check("brake.line_lag_s", b.line_lag_s, Positive);
        let dr = &self.drum;
        check("drum.fixed_mass_kg", dr.fixed_mass_kg, Positive);
        check("drum.radius_m", dr.radius_m, Positive);
        check("drum.decel_filter_s", dr.decel_filter_s, NonNegative);
        let a = &self.abs;
        check(
            "abs.cutoff_speed_m_per_s",
            a.cutoff_speed_m_per_s,
            NonNegative,
        );
        check("abs.accel_filter_s", a.accel_filter_s, NonNegative);
        let r = &a.rule_based;
        check(
            "abs.rule_based.decel_threshold_g",
            r.decel_threshold_g,
            Positive,
        );
        check(
            "abs.rule_based.accel_threshold_g",
            r.accel_threshold_g,
            Positive,
        );
        check(
            "abs.rule_based.large_accel_threshold_g",
            r.large_accel_threshold_g,
            Positive,
        );
        check("abs.rule_based.slip_threshold", r.slip_threshold, Positive);
        check("abs.rule_based.reapply_slip", r.reapply_slip, NonNegative);
        check(
            "abs.rule_based.reapply_build_s",
            r.reapply_build_s,
            Positive,
        );
        check(
            "abs.rule_based.reapply_hold_s",
            r.reapply_hold_s,
            NonNegative,
        );
        check(
            "abs.rule_based.fast_reapply_fraction",
            r.fast_reapply_fraction,
            NonNegative,
        );
        let sr = &a.slip_regulator;
        check("abs.slip_regulator.target_slip", sr.target_slip, Positive);
        check("abs.slip_regulator.kp_bar", sr.kp_bar, NonNegative);
        check(
            "abs.slip_regulator.ki_bar_per_s",
            sr.ki_bar_per_s,
            NonNegative,
        );
        check(
            "abs.slip_regulator.deadband_bar",
            sr.deadband_bar,
            NonNegative,
        );

        let (sprung, plate) = (self.emulation.sprung_mass_kg, c.adapter_plate_mass_kg);
        if sprung.is_finite() && plate.is_finite() && sprung <= plate {
            out.push(Violation {
                key: "emulation.sprung_mass_kg".to_owned(),
                value: sprung.to_string(),
                reason: format!(
                    "must be greater than corner.adapter_plate_mass_kg = {plate} kg: the actuator \
                     emulates M_sprung - M_AP, which must be a positive mass"
                ),
            });
        }
        if self.emulation.io_latency_samples > MAX_IO_LATENCY_SAMPLES {
            out.push(Violation {
                key: "emulation.io_latency_samples".to_owned(),
                value: self.emulation.io_latency_samples.to_string(),
                reason: format!("must be at most {MAX_IO_LATENCY_SAMPLES}"),
            });
        }
        for (key, slip) in [
            ("abs.rule_based.slip_threshold", a.rule_based.slip_threshold),
            (
                "abs.slip_regulator.target_slip",
                a.slip_regulator.target_slip,
            ),
        ] {
            if slip >= 1.0 {
                out.push(Violation {
                    key: key.to_owned(),
                    value: slip.to_string(),
                    reason: "a slip must be below 1 (1 is a locked wheel)".to_owned(),
                });
            }
        }
        let rate = self.emulation.rate_hz;
        if rate.is_finite() && d.velocity_loop_rate_hz.is_finite() && d.velocity_loop_rate_hz < rate
        {
            out.push(Violation {
                key: "drive.velocity_loop_rate_hz".to_owned(),
                value: d.velocity_loop_rate_hz.to_string(),
                reason: format!("must not be slower than emulation.rate_hz = {rate} Hz"),
            });
        }
        out
    }

    /// Values that are legal but tell an inconsistent story; callers log these.
    pub fn warnings(&self) -> Vec<String> {
        let mut out = Vec::new();
        let corner_mass = self.emulation.sprung_mass_kg + self.corner.unsprung_mass_kg;
        let quarter_vehicle = self.vehicle.mass_kg / 4.0;
        if (corner_mass - quarter_vehicle).abs() > 0.25 * quarter_vehicle {
            out.push(format!(
                "corner mass M_sprung + M_US = {corner_mass} kg differs by more than 25% from a \
                 quarter of vehicle.mass_kg ({quarter_vehicle} kg): load transfer (eq. 16) is \
                 computed for the {} kg vehicle while the corner carries a {:.0} kg car's load",
                self.vehicle.mass_kg,
                4.0 * corner_mass
            ));
        }
        out
    }
}

#[derive(Clone, Copy)]
enum Rule {
    Finite,
    Positive,
    NonNegative,
}
