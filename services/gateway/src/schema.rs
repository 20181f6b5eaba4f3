//! Keys and schemas on zenoh. A topic `rigstack/sensor` of rig `rig-1` goes
//! out as `rigstack/rig-1/sensor`; every sample's encoding is
//! `application/cdr;rigstack::SensorFrame/1` (zenoh's CDR encoding with the
//! iceoryx2 type name and layout version as its schema), and a queryable at
//! `rigstack/rig-1/sensor/schema` answers with [`TopicSchema`] as JSON: the
//! ros2msg definition, its name and the type name, as the recordings'
//! channels carry them. `rigstack/rig-1/gateway/status` answers with the
//! gateway's counts ([`crate::GatewayStatus`]).

use serde::Serialize;

use rig_msgs::topics::Topic;

use crate::GatewayError;

/// What every key of the rig starts with.
pub const KEY_ROOT: &str = "rigstack";
/// The suffix of a topic's schema queryable.
pub const SCHEMA_SUFFIX: &str = "schema";

/// The zenoh key of `topic` (`rigstack/sensor`) of rig `rig_id`:
/// `rigstack/<rig_id>/sensor`.
pub fn topic_key(rig_id: &str, topic: &str) -> String {
    let short = topic
        .strip_prefix(KEY_ROOT)
        .and_then(|t| t.strip_prefix('/'))
        .unwrap_or(topic);
    format!("{KEY_ROOT}/{rig_id}/{short}")
}

/// The key of the gateway's own status queryable.
pub fn status_key(rig_id: &str) -> String {
    format!("{KEY_ROOT}/{rig_id}/gateway/status")
}

/// A topic's schema as its queryable answers it (JSON).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TopicSchema {
    /// The iceoryx2 service (`rigstack/sensor`).
    pub topic: &'static str,
    /// Where its samples go (`rigstack/rig-1/sensor`).
    pub key: String,
    /// The iceoryx2 type name with its layout version
    /// (`rigstack::SensorFrame/1`), also in each sample's encoding.
    pub type_name: &'static str,
    /// The ROS 2 name (`rigstack/msg/SensorFrame`).
    pub schema_name: String,
    pub schema_encoding: &'static str,
    /// The ros2msg definition: `<type> <name>` per line.
    pub schema: String,
    pub message_encoding: &'static str,
    /// Every this many ticks goes out (1: all; commands always 1).
    pub decimation: u64,
}

impl TopicSchema {
    pub fn of<T: Topic + Serialize + Default>(
        rig_id: &str,
        decimation: u64,
    ) -> Result<Self, GatewayError> {
        // SAFETY: `type_name` is a plain getter of the name the payload
        // declares; the unsafe contract (identical layouts across
        // processes) concerns its implementors, not its callers.
        let type_name = unsafe { <T as rig_msgs::ZeroCopySend>::type_name() };
        Ok(TopicSchema {
            topic: T::SPEC.name,
            key: topic_key(rig_id, T::SPEC.name),
            type_name,
            schema_name: rig_cdr::schema_name(type_name),
            schema_encoding: rig_cdr::SCHEMA_ENCODING,
            schema: rig_cdr::message_definition(&T::default())?,
            message_encoding: rig_cdr::MESSAGE_ENCODING,
            decimation,
        })
    }

    /// The key of its queryable: `rigstack/<rig_id>/<topic>/schema`.
    pub fn query_key(&self) -> String {
        format!("{}/{SCHEMA_SUFFIX}", self.key)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rig_msgs::{BrakeSelect, SensorFrame};

    #[test]
    fn a_topic_goes_out_under_the_rig_id_without_its_own_prefix() {
        assert_eq!(
            topic_key("rig-1", "rigstack/sensor"),
            "rigstack/rig-1/sensor"
        );
        assert_eq!(
            topic_key("lab_b", "rigstack/brake_select"),
            "rigstack/lab_b/brake_select"
        );
        assert_eq!(status_key("rig-1"), "rigstack/rig-1/gateway/status");
    }

    #[test]
    fn the_sensor_schema_names_the_wire_type_and_lists_its_fields_in_order() {
        let s = TopicSchema::of::<SensorFrame>("rig-1", 1).expect("schema");
        assert_eq!(s.type_name, "rigstack::SensorFrame/1");
        assert_eq!(s.schema_name, "rigstack/msg/SensorFrame");
        assert_eq!(s.schema_encoding, "ros2msg");
        assert_eq!(s.message_encoding, "cdr");
        assert_eq!(s.query_key(), "rigstack/rig-1/sensor/schema");
        let lines: Vec<&str> = s.schema.lines().collect();
        assert_eq!(lines.first(), Some(&"uint64 tick"));
        assert_eq!(lines.get(1), Some(&"float64 time_s"));
        assert_eq!(lines.last(), Some(&"uint32 safe_state_cause"));
        assert_eq!(lines.len(), 11);
        let b = TopicSchema::of::<BrakeSelect>("rig-1", 1).expect("schema");
        assert_eq!(b.key, "rigstack/rig-1/brake_select");
    }
}
