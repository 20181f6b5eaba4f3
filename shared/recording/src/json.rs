//! The JSON encoding of the messages and its one wrinkle: JSON has no NaN,
//! so non-finite floats are written as `null` (serde_json's choice), the
//! schemas allow `null` wherever a number is, and the reader turns `null`
//! back into NaN where a float is expected ([`decode`]).

use serde::de::DeserializeOwned;
use serde_json::Value;

use crate::RecordingError;
use crate::format::{GAP_SCHEMA_NAME, GAP_TOPIC, Recorded, RecordingGap};

/// Decodes one message of `topic`, `null` read as NaN for a float.
pub(crate) fn decode<T: DeserializeOwned>(
    topic: &str,
    sequence: u32,
    data: &[u8],
) -> Result<T, RecordingError> {
    let error = |source| RecordingError::Decode {
        topic: topic.to_owned(),
        sequence,
        source,
    };
    let value: Value = serde_json::from_slice(data).map_err(error)?;
    T::deserialize(NullAsNan(value)).map_err(error)
}

/// The JSON Schema of the gap records, as written to the file.
pub fn gap_json_schema() -> Result<Vec<u8>, RecordingError> {
    let mut schema = schemars::schema_for!(RecordingGap).to_value();
    if let Value::Object(map) = &mut schema {
        map.insert(
            "$comment".to_owned(),
            Value::String(format!(
                "rigstack recording gap on `{GAP_TOPIC}`: ticks of `topic` the recording lacks"
            )),
        );
    }
    serde_json::to_vec(&schema).map_err(|source| RecordingError::Schema {
        type_name: GAP_SCHEMA_NAME,
        source,
    })
}

/// The JSON Schema of a recorded payload, as written to the file: the
/// schemars schema with `null` allowed wherever a number is (non-finite
/// floats are written as `null`).
pub fn json_schema<T: Recorded>() -> Result<Vec<u8>, RecordingError> {
    let mut schema = schemars::schema_for!(T).to_value();
    allow_null_numbers(&mut schema);
    if let Value::Object(map) = &mut schema {
        map.insert(
            "$comment".to_owned(),
            Value::String(format!(
                "iceoryx2 payload {} on `{}`; non-finite numbers are written as null",
                T::wire_type_name(),
                T::SPEC.name
            )),
        );
    }
    serde_json::to_vec(&schema).map_err(|source| RecordingError::Schema {
        type_name: T::wire_type_name(),
        source,
    })
}

fn allow_null_numbers(value: &mut Value) {
    match value {
        Value::Object(map) => {
            if map.get("type").and_then(Value::as_str) == Some("number") {
                map.insert("type".to_owned(), serde_json::json!(["number", "null"]));
            }
            map.values_mut().for_each(allow_null_numbers);
        }
        Value::Array(items) => items.iter_mut().for_each(allow_null_numbers),
        _ => {}
    }
}

/// Deserializes from a JSON value, reading `null` as NaN where a float is
/// expected (serde_json writes non-finite floats as `null`).
struct NullAsNan(Value);

impl<'de> serde::Deserializer<'de> for NullAsNan {
    type Error = serde_json::Error;

    fn deserialize_any<V: serde::de::Visitor<'de>>(
        self,
        visitor: V,
    ) -> Result<V::Value, Self::Error> {
        match self.0 {
            Value::Array(items) => visitor.visit_seq(NullAsNanSeq(items.into_iter())),
            Value::Object(map) => visitor.visit_map(NullAsNanMap {
                entries: map.into_iter(),
                value: None,
            }),
            other => other.deserialize_any(visitor),
        }
    }

    fn deserialize_f64<V: serde::de::Visitor<'de>>(
        self,
        visitor: V,
    ) -> Result<V::Value, Self::Error> {
        match self.0 {
            Value::Null => visitor.visit_f64(f64::NAN),
            other => other.deserialize_f64(visitor),
        }
    }

    fn deserialize_f32<V: serde::de::Visitor<'de>>(
        self,
        visitor: V,
    ) -> Result<V::Value, Self::Error> {
        match self.0 {
            Value::Null => visitor.visit_f32(f32::NAN),
            other => other.deserialize_f32(visitor),
        }
    }

    fn deserialize_option<V: serde::de::Visitor<'de>>(
        self,
        visitor: V,
    ) -> Result<V::Value, Self::Error> {
        match self.0 {
            Value::Null => visitor.visit_none(),
            other => visitor.visit_some(NullAsNan(other)),
        }
    }

    fn deserialize_newtype_struct<V: serde::de::Visitor<'de>>(
        self,
        _name: &'static str,
        visitor: V,
    ) -> Result<V::Value, Self::Error> {
        visitor.visit_newtype_struct(self)
    }

    serde::forward_to_deserialize_any! {
        bool i8 i16 i32 i64 i128 u8 u16 u32 u64 u128 char str string bytes byte_buf unit unit_struct seq
        tuple tuple_struct map struct enum identifier ignored_any
    }
}

struct NullAsNanSeq(std::vec::IntoIter<Value>);

impl<'de> serde::de::SeqAccess<'de> for NullAsNanSeq {
    type Error = serde_json::Error;

    fn next_element_seed<T: serde::de::DeserializeSeed<'de>>(
        &mut self,
        seed: T,
    ) -> Result<Option<T::Value>, Self::Error> {
        self.0
            .next()
            .map(|v| seed.deserialize(NullAsNan(v)))
            .transpose()
    }

    fn size_hint(&self) -> Option<usize> {
        Some(self.0.len())
    }
}

struct NullAsNanMap {
    entries: serde_json::map::IntoIter,
    value: Option<Value>,
}

impl<'de> serde::de::MapAccess<'de> for NullAsNanMap {
    type Error = serde_json::Error;

    fn next_key_seed<K: serde::de::DeserializeSeed<'de>>(
        &mut self,
        seed: K,
    ) -> Result<Option<K::Value>, Self::Error> {
        match self.entries.next() {
            Some((key, value)) => {
                self.value = Some(value);
                seed.deserialize(NullAsNan(Value::String(key))).map(Some)
            }
            None => Ok(None),
        }
    }

    fn next_value_seed<V: serde::de::DeserializeSeed<'de>>(
        &mut self,
        seed: V,
    ) -> Result<V::Value, Self::Error> {
        let value = self
            .value
            .take()
            .ok_or_else(|| serde::de::Error::custom("value without a key"))?;
        seed.deserialize(NullAsNan(value))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Recording;
    use crate::testing::{brake, write_run};
    use rig_msgs::BrakeCommand;

    #[test]
    fn non_finite_floats_are_written_as_null_and_read_back_as_nan() {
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
        let schema: Value =
            serde_json::from_slice(&json_schema::<BrakeCommand>().expect("schema")).expect("json");
        assert_eq!(
            schema["properties"]["pressure_demand_bar"]["type"],
            serde_json::json!(["number", "null"])
        );
    }

    #[test]
    fn null_reads_as_nan_for_a_float_and_as_none_for_an_option() {
        #[derive(Debug, serde::Deserialize)]
        struct Nested {
            values: [f64; 2],
            maybe: Option<f32>,
            count: u32,
        }
        let data = br#"{"values": [null, 2.5], "maybe": null, "count": 3}"#;
        let nested: Nested = decode("test", 0, data).expect("decodes");
        assert!(nested.values[0].is_nan());
        assert_eq!(
            (nested.values[1], nested.maybe, nested.count),
            (2.5, None, 3)
        );
        let err = decode::<Nested>("test", 9, br#"{"values": [1.0, 2.0], "count": null}"#)
            .expect_err("null is no integer");
        assert!(
            matches!(err, RecordingError::Decode { sequence: 9, .. }),
            "{err}"
        );
    }
}
