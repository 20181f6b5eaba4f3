//! rigstack's CAN codec against cantools (PyPI), which reads the same DBC
//! independently: for every message of `config/rig.dbc` and of a byte-order
//! fixture (Motorola across byte boundaries, odd Intel placements, an
//! extended id, a 64-bit signal, a multiplexed message), random and edge
//! values are
//! - encoded by rigstack and decoded by cantools, and
//! - encoded by cantools and decoded by rigstack,
//!
//! and each decoded value must be within half an LSB of the value put in
//! (plus float rounding, 4 ulp of the value). The raw integers both sides
//! produce may differ by at most one (rounding of exact ties: cantools
//! rounds half to even, rigstack half away from zero).
//!
//! cantools comes from the tests' Python environment (`rig_testkit::python()`:
//! a venv under `target/py` with `tools/requirements-test.txt`), made on first
//! use; when it cannot be made, the test fails saying why.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use rig_can::dbc::load_file;
use rig_can::signal::{Mux, SignalTable};
use rig_can::{CanFrame, RigCanMap};
use serde_json::{Value, json};

const CASES_PER_MESSAGE: usize = 300;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn script() -> PathBuf {
    root().join("tools/cantools_frames.py")
}

fn run_cantools(dbc: &Path, mode: &str, input: &Value) -> Value {
    // The venv of rig_testkit::python() has cantools (tools/requirements-test.txt).
    let python = rig_testkit::python();
    let mut child = Command::new(&python)
        .arg(script())
        .arg(dbc)
        .arg(mode)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("cannot run {}: {e}", python.display()));
    child
        .stdin
        .take()
        .expect("stdin")
        .write_all(input.to_string().as_bytes())
        .expect("write cases");
    let out = child.wait_with_output().expect("python runs");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.code() != Some(3),
        "cantools is missing from {} although {} lists it: {stderr}",
        python.display(),
        rig_testkit::python_requirements().display()
    );
    assert!(
        out.status.success(),
        "cantools_frames.py {mode} failed: {stderr}"
    );
    serde_json::from_slice(&out.stdout).expect("cantools_frames.py prints JSON")
}

/// A small deterministic generator (xorshift64*), so failures reproduce.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }
    fn unit(&mut self) -> f64 {
        (self.next() >> 11) as f64 / (1u64 << 53) as f64
    }
}

struct Case {
    message: usize,
    values: Vec<(usize, f64)>,
}

/// A value for signal `s`: edges for the first cases, then random; integer
/// signals get integers, a 64-bit signal only values a double holds exactly.
fn value(table: &SignalTable, m: usize, s: usize, n: usize, rng: &mut Rng) -> f64 {
    let spec = &table.messages()[m].signals[s];
    let integer = spec.factor == 1.0 && spec.offset == 0.0;
    let (lo, hi) = if spec.has_range() {
        (spec.min, spec.max)
    } else {
        let bits = i32::from(spec.length);
        if spec.signed {
            (-(2f64.powi(bits - 1)), 2f64.powi(bits - 1) - 1.0)
        } else {
            (0.0, 2f64.powi(bits) - 1.0)
        }
    };
    if spec.length == 64 && !spec.has_range() {
        return match n {
            0 => 0.0,
            // The largest u64 a double holds exactly.
            1 => (u64::MAX - 2047) as f64,
            _ => (rng.next() & !0x7FF) as f64,
        };
    }
    let v = match n {
        0 => lo,
        1 => hi,
        _ => lo + rng.unit() * (hi - lo),
    };
    if integer { v.round().clamp(lo, hi) } else { v }
}

fn cases(table: &SignalTable, rng: &mut Rng) -> Vec<Case> {
    let mut out = Vec::new();
    for (m, msg) in table.messages().iter().enumerate() {
        let selectors: Vec<u64> = msg
            .signals
            .iter()
            .filter_map(|s| match s.mux {
                Mux::Selected(v) => Some(v),
                _ => None,
            })
            .collect();
        for n in 0..CASES_PER_MESSAGE {
            let switch = (!selectors.is_empty())
                .then(|| selectors[(rng.next() % selectors.len() as u64) as usize]);
            let values = msg
                .signals
                .iter()
                .enumerate()
                .filter_map(|(s, spec)| match spec.mux {
                    Mux::Switch => Some((s, switch.unwrap_or(0) as f64)),
                    Mux::Selected(v) if Some(v) != switch => None,
                    _ => Some((s, value(table, m, s, n, rng))),
                })
                .collect();
            out.push(Case { message: m, values });
        }
    }
    out
}

fn tolerance(lsb: f64, value: f64) -> f64 {
    0.5 * lsb + 4.0 * f64::EPSILON * value.abs()
}

fn hex(data: &[u8]) -> String {
    data.iter().map(|b| format!("{b:02x}")).collect()
}

fn unhex(text: &str) -> Vec<u8> {
    (0..text.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&text[i..i + 2], 16).expect("hex"))
        .collect()
}

fn check_both_ways(dbc: &Path, seed: u64) {
    let table = load_file(dbc).expect("the DBC loads");
    let mut rng = Rng(seed);
    let cases = cases(&table, &mut rng);
    let name = |c: &Case, s: usize| table.messages()[c.message].signals[s].name.clone();

    // rigstack encodes, cantools decodes.
    let ours: Vec<CanFrame> = cases
        .iter()
        .map(|c| {
            table
                .encode(c.message, &c.values)
                .unwrap_or_else(|e| panic!("{}: {e}", table.messages()[c.message].name))
        })
        .collect();
    let frames: Vec<Value> = ours
        .iter()
        .map(|f| json!({"id": f.id, "extended": f.extended, "data": hex(f.payload())}))
        .collect();
    let decoded = run_cantools(dbc, "decode", &Value::Array(frames));
    for (case, got) in cases.iter().zip(decoded.as_array().expect("array")) {
        let msg = &table.messages()[case.message];
        assert_eq!(got["message"], msg.name.as_str());
        for &(s, v) in &case.values {
            let theirs = got["signals"][name(case, s)].as_f64().unwrap_or_else(|| {
                panic!("cantools did not decode {}.{}", msg.name, name(case, s))
            });
            let tol = tolerance(msg.signals[s].lsb(), v);
            assert!(
                (theirs - v).abs() <= tol,
                "rigstack -> cantools {}.{}: put {v}, cantools read {theirs} (tolerance {tol})",
                msg.name,
                name(case, s)
            );
        }
    }

    // cantools encodes, rigstack decodes.
    let input: Vec<Value> = cases
        .iter()
        .map(|c| {
            let signals: serde_json::Map<String, Value> = c
                .values
                .iter()
                .map(|&(s, v)| {
                    let spec = &table.messages()[c.message].signals[s];
                    let number = if spec.factor == 1.0 && spec.offset == 0.0 {
                        json!(v as i128)
                    } else {
                        json!(v)
                    };
                    (name(c, s), number)
                })
                .collect();
            json!({"message": table.messages()[c.message].name, "signals": signals})
        })
        .collect();
    let encoded = run_cantools(dbc, "encode", &Value::Array(input));
    let mut seen = vec![false; table.messages().len()];
    for ((case, theirs), mine) in cases
        .iter()
        .zip(encoded.as_array().expect("array"))
        .zip(&ours)
    {
        let msg = &table.messages()[case.message];
        let data = unhex(theirs["data"].as_str().expect("data"));
        assert_eq!(
            data.len(),
            usize::from(msg.dlc),
            "{}: cantools length",
            msg.name
        );
        assert_eq!(
            theirs["id"].as_u64(),
            Some(u64::from(msg.id)),
            "{}",
            msg.name
        );
        let mut payload = [0u8; 8];
        payload[..data.len()].copy_from_slice(&data);
        let frame = CanFrame::with_dlc(msg.id, msg.extended, msg.dlc, payload);
        let back = table
            .decode(&frame)
            .expect("a DBC message")
            .unwrap_or_else(|e| panic!("rigstack cannot decode cantools' {}: {e}", msg.name));
        for &(s, v) in &case.values {
            let spec = &msg.signals[s];
            let got = back.get(s).expect("signal present");
            let tol = tolerance(spec.lsb(), v);
            assert!(
                (got - v).abs() <= tol,
                "cantools -> rigstack {}.{}: put {v}, rigstack read {got} (tolerance {tol})",
                msg.name,
                spec.name
            );
            let (a, b) = (spec.extract(&frame.data), spec.extract(&mine.data));
            assert!(
                a.abs_diff(b) <= 1 || spec.raw_number(a) == spec.raw_number(b),
                "{}.{}: raw {a:#x} from cantools, {b:#x} from rigstack for {v}",
                msg.name,
                spec.name
            );
        }
        seen[case.message] = true;
    }
    assert!(seen.iter().all(|s| *s), "every message was compared");
}

#[test]
fn the_rig_dbc_codec_agrees_with_cantools_both_ways_for_every_message() {
    let dbc = root().join("config/rig.dbc");
    // The file is the rig's map: it must also pass the rig's own checks.
    RigCanMap::from_dbc_file(&dbc).expect("rig.dbc has every signal the rig needs");
    check_both_ways(&dbc, 0x5EED_CAFE);
}

#[test]
fn motorola_odd_intel_extended_and_multiplexed_signals_agree_with_cantools() {
    check_both_ways(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/byte_orders.dbc"),
        0xB16_E4D1A4,
    );
}
