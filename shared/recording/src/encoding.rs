//! The messages' encoding in a recording: ROS 2 message definitions for the
//! schemas and CDR for the messages, as `rig_cdr` defines them (its docs
//! say why this encoding). This module ties it to the recording's types and
//! errors.

use serde::de::DeserializeOwned;

use crate::RecordingError;
use crate::format::{GAP_SCHEMA_NAME, Recorded, RecordingGap};

/// The schema of a recorded payload: its ROS 2 message definition.
pub fn message_schema<T: Recorded>() -> Result<Vec<u8>, RecordingError> {
    rig_cdr::message_definition(&T::default())
        .map(String::into_bytes)
        .map_err(|source| RecordingError::Schema {
            type_name: T::wire_type_name(),
            source,
        })
}

/// The schema of the gap records.
pub fn gap_schema() -> Result<Vec<u8>, RecordingError> {
    let sample = RecordingGap::new("", 0, 0, "");
    rig_cdr::message_definition(&sample)
        .map(String::into_bytes)
        .map_err(|source| RecordingError::Schema {
            type_name: GAP_SCHEMA_NAME,
            source,
        })
}

/// Decodes one message of `topic`.
pub(crate) fn decode<T: DeserializeOwned>(
    topic: &str,
    sequence: u32,
    data: &[u8],
) -> Result<T, RecordingError> {
    rig_cdr::decode(data).map_err(|source| RecordingError::Decode {
        topic: topic.to_owned(),
        sequence,
        source,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Recording;
    use crate::testing::{brake, write_run};
    use rig_msgs::BrakeCommand;

    #[test]
    fn non_finite_floats_are_recorded_and_read_back_as_themselves() {
        let rec = Recording::from_bytes(&write_run(3, 100, None)).expect("reads");
        let b = rec.brake[1];
        assert!(b.pressure_demand_bar.is_nan());
        assert_eq!(
            BrakeCommand {
                pressure_demand_bar: 0.0,
                ..b
            },
            BrakeCommand {
                pressure_demand_bar: 0.0,
                ..brake(1)
            }
        );
    }

    #[test]
    fn the_gap_records_schema_is_its_fields_as_a_ros_2_message() {
        let schema = String::from_utf8(gap_schema().expect("schema")).expect("text");
        assert_eq!(
            schema,
            "string topic\nuint64 first_missing_tick\nuint64 last_missing_tick\n\
             uint64 missing_ticks\nstring reason\n"
        );
        let brake =
            String::from_utf8(message_schema::<BrakeCommand>().expect("schema")).expect("text");
        assert!(
            brake.starts_with("uint64 tick\nfloat64 time_s\n"),
            "{brake}"
        );
        assert!(brake.contains("float64 pressure_demand_bar\n"), "{brake}");
    }
}
