use rig_msgs::{BrakeCommand, Heartbeat, RunControl, SensorFrame};

use super::*;

/// The payload's bytes as iceoryx2 carries them.
fn payload_bytes<T: Copy>(value: &T) -> Vec<u8> {
    // SAFETY: the payloads are `#[repr(C)]` structs of integers, doubles
    // and explicit padding fields (rig_msgs documents and tests every
    // offset), so every byte is initialised.
    unsafe { std::slice::from_raw_parts((value as *const T).cast::<u8>(), size_of::<T>()).to_vec() }
}

/// Each topic's payload with every field set to something other than 0.
macro_rules! check_every_topic {
    ($($(#[$doc:meta])* $field:ident: $ty:ty = $spec:ident $body:tt),* $(,)?) => {
        fn every_topic_is_its_payload_bytes_after_the_header() {
            $({
                let mut value = <$ty>::default();
                // Every byte 0x5a, then the fields a serde read checks.
                // SAFETY: as in `payload_bytes`; any bit pattern is a valid
                // value of these plain-old-data structs.
                unsafe {
                    std::ptr::write_bytes((&mut value as *mut $ty).cast::<u8>(), 0x5a, size_of::<$ty>());
                }
                let encoded = encode(&value).expect("encodes");
                assert_eq!(&encoded[..4], &CDR_LE_HEADER, stringify!($ty));
                assert_eq!(encoded[4..], payload_bytes(&value)[..], stringify!($ty));
                let back: $ty = decode(&encoded).expect("decodes");
                assert_eq!(payload_bytes(&back), payload_bytes(&value), stringify!($ty));
                message_definition(&value).expect(stringify!($ty));
            })*
        }
    };
}
rig_msgs::for_each_topic!(check_every_topic);

#[test]
fn a_cdr_message_of_every_topic_is_the_header_then_the_iceoryx2_payload() {
    every_topic_is_its_payload_bytes_after_the_header();
}

#[test]
fn the_sensor_frames_definition_lists_its_documented_layout_in_order() {
    // rig_msgs::SensorFrame's documented layout, written out by hand.
    let expected = "uint64 tick\nfloat64 time_s\nfloat64 load_cell_force_n\n\
        float64 actuator_position_m\nfloat64 actuator_velocity_m_per_s\n\
        float64 drum_speed_m_per_s\nfloat64 drum_distance_m\n\
        float64 wheel_speed_rad_per_s\nfloat64 brake_pressure_bar\n\
        uint32 status\nuint32 safe_state_cause\n";
    assert_eq!(
        message_definition(&SensorFrame::default()).expect("definition"),
        expected
    );
    let control = message_definition(&RunControl::default()).expect("definition");
    assert_eq!(
        control,
        "uint64 sequence\nuint8 command\nuint8 slot\nuint16 run\nuint8[4] padding\nuint64 tick\n"
    );
}

#[test]
fn non_finite_doubles_survive_the_round_trip_bit_for_bit() {
    let command = BrakeCommand {
        tick: 3,
        pressure_demand_bar: f64::NAN,
        supply_pressure_bar: f64::NEG_INFINITY,
        ..BrakeCommand::default()
    };
    let back: BrakeCommand = decode(&encode(&command).expect("encodes")).expect("decodes");
    assert_eq!(
        back.pressure_demand_bar.to_bits(),
        f64::NAN.to_bits(),
        "the same NaN"
    );
    assert_eq!(back.supply_pressure_bar, f64::NEG_INFINITY);
}

#[test]
fn strings_are_a_length_with_the_terminator_then_the_bytes_as_ros_2_writes_them() {
    #[derive(Serialize, serde::Deserialize, Debug, PartialEq)]
    struct Gap {
        topic: String,
        first: u64,
    }
    let gap = Gap {
        topic: "ab".to_owned(),
        first: 7,
    };
    let encoded = encode(&gap).expect("encodes");
    // Length 3 ("ab" and NUL), the bytes, padding to 8, the u64.
    assert_eq!(
        encoded,
        [
            0, 1, 0, 0, 3, 0, 0, 0, b'a', b'b', 0, 0, 7, 0, 0, 0, 0, 0, 0, 0
        ]
    );
    assert_eq!(decode::<Gap>(&encoded).expect("decodes"), gap);
    assert_eq!(
        message_definition(&gap).expect("definition"),
        "string topic\nuint64 first\n"
    );
}

#[test]
fn schema_names_follow_ros_and_drop_the_layout_version() {
    assert_eq!(
        schema_name("rigstack::SensorFrame/1"),
        "rigstack/msg/SensorFrame"
    );
    assert_eq!(
        schema_name("rigstack::Heartbeat/3"),
        "rigstack/msg/Heartbeat"
    );
    assert_eq!(schema_name("RecordingGap"), "rigstack/msg/RecordingGap");
}

#[test]
fn a_message_without_the_header_or_with_bytes_left_over_is_refused() {
    let beat = encode(&Heartbeat::default()).expect("encodes");
    let err = decode::<Heartbeat>(&beat[4..]).expect_err("no header");
    assert!(matches!(err, CdrError::Header { .. }), "{err}");
    let mut long = beat.clone();
    long.extend_from_slice(&[0; 8]);
    let err = decode::<Heartbeat>(&long).expect_err("trailing bytes");
    assert!(matches!(err, CdrError::Trailing { extra: 8, .. }), "{err}");
    let err = decode::<Heartbeat>(&beat[..20]).expect_err("cut short");
    assert!(matches!(err, CdrError::Cdr(_)), "{err}");
}
