//! The logger's recordings keep every double exactly, NaN and the
//! infinities included: CDR writes a double's 8 bytes (JSON, the format
//! before, printed digits and wrote NaN as `null`).

use std::io::Cursor;

use rig_msgs::{SensorFrame, status};
use rig_recording::{Recording, RecordingWriter};

#[test]
fn arbitrary_doubles_survive_a_recording_bit_for_bit() {
    // A cheap deterministic generator over the whole range of doubles the
    // rig produces: 17-significant-digit values of every magnitude.
    let mut state: u64 = 0x9E37_79B9_7F4A_7C15;
    let mut next = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state >> 11) as f64 / (1u64 << 53) as f64
    };
    let frames: Vec<SensorFrame> = (0..2000)
        .map(|tick| SensorFrame {
            tick,
            time_s: tick as f64 * 1e-3,
            load_cell_force_n: (next() - 0.5) * 1e4,
            actuator_position_m: (next() - 0.5) * 0.2,
            actuator_velocity_m_per_s: (next() - 0.5) * 1e-7,
            drum_speed_m_per_s: next() * 30.0,
            drum_distance_m: next() * 1e3,
            wheel_speed_rad_per_s: next() * 100.0,
            brake_pressure_bar: match tick % 4 {
                0 => f64::NAN,
                1 => f64::INFINITY,
                _ => next() * 1e-300,
            },
            status: status::SIMULATED,
            safe_state_cause: 0,
        })
        .collect();

    let mut writer = RecordingWriter::new(Cursor::new(Vec::new()), 0).expect("writer");
    for frame in &frames {
        writer.write(frame).expect("write");
    }
    let bytes = writer.finish().expect("finish").into_inner();
    let rec = Recording::from_bytes(&bytes).expect("reads");
    assert_eq!(rec.sensor.len(), frames.len());
    for (read, written) in rec.sensor.iter().zip(&frames) {
        // By bits: NaN != NaN.
        let bits = |f: &SensorFrame| {
            [
                f.load_cell_force_n,
                f.actuator_velocity_m_per_s,
                f.brake_pressure_bar,
            ]
            .map(f64::to_bits)
        };
        assert_eq!(bits(read), bits(written), "tick {}", written.tick);
        assert_eq!(
            read.drum_distance_m, written.drum_distance_m,
            "tick {}",
            written.tick
        );
    }
}
