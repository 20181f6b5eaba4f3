//! Recordings: every topic of a run in one MCAP file, written by the logger
//! and read back here. [`format`](mod@format) explains the file format; the
//! crate is cut by concern:
//!
//! | module | what |
//! |---|---|
//! | [`format`](mod@format) | the format: constants, gap records, metadata records, part names |
//! | `json` | the JSON encoding: schemas, non-finite floats as `null` |
//! | `writer` | [`RecordingWriter`] |
//! | `reader` | [`Recording`], read linearly, torn tail tolerated |
//! | `queries` | per-tick records, applied slots, swaps, shadow comparisons |
//! | `merge` | [`merge_segments`]: a run's parts into one recording |
//! | `tick_ranges` | sets of ticks as ranges, for the merge |
//!
//! The channels the writer opens and the reader's message lists come from
//! the topic table (`rig_msgs::for_each_topic!`).

pub mod format;
mod json;
mod merge;
mod queries;
mod reader;
mod tick_ranges;
mod writer;

#[cfg(test)]
mod testing;

use std::path::PathBuf;

use thiserror::Error;

pub use format::{
    GAP_ALL_TOPICS, GAP_SCHEMA_NAME, GAP_TOPIC, LOGGER_METADATA, LoggerMetadata, MESSAGE_ENCODING,
    Metadata, NANOS_PER_SECOND, RUN_METADATA, Recorded, RecordingGap, SCHEMA_ENCODING, TICK_TOPICS,
    TopicCounts, gap_reason, log_time_ns, part_file_name, part_metadata_name, part_path,
};
pub use json::{gap_json_schema, json_schema};
pub use merge::{MergeReport, find_parts, merge_segments};
pub use queries::{ControllerSwap, RELEASED_CONTROLLER, ShadowComparison, UNKNOWN_CONTROLLER};
pub use reader::Recording;
pub use writer::RecordingWriter;

#[derive(Debug, Error)]
pub enum RecordingError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("MCAP: {0}")]
    Mcap(#[from] mcap::McapError),
    #[error("JSON schema of {type_name}: {source}")]
    Schema {
        type_name: &'static str,
        #[source]
        source: serde_json::Error,
    },
    #[error("encoding a `{topic}` message: {source}")]
    Encode {
        topic: &'static str,
        #[source]
        source: serde_json::Error,
    },
    #[error("decoding `{topic}` message (sequence {sequence}): {source}")]
    Decode {
        topic: String,
        sequence: u32,
        #[source]
        source: serde_json::Error,
    },
    #[error("channel `{topic}` has message encoding `{encoding}`, expected `{MESSAGE_ENCODING}`")]
    Encoding { topic: String, encoding: String },
    #[error("message on unknown channel {0}")]
    UnknownChannel(u16),
    #[error("not an MCAP file: {0}")]
    NotMcap(mcap::McapError),
    #[error("channel `{topic}` refers to schema {schema_id}, which the file has not defined")]
    UnknownSchema { topic: String, schema_id: u16 },
    #[error("{0}: the merged recording cannot be one of its parts")]
    MergeIntoPart(PathBuf),
}
