//! Reading a recording back ([`Recording`]).
//!
//! [`Recording::read`] reads the file linearly and tolerates a torn tail: a
//! file whose writer was killed has no summary or footer, and may end in the
//! middle of a chunk. Reading then stops quietly at the first error and
//! reports [`Recording::torn_tail`].

use std::collections::BTreeMap;
use std::io::Read;
use std::path::Path;

use mcap::records::Record;
use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};
use rig_msgs::topics::Topic;

use crate::RecordingError;
use crate::encoding::decode;
use crate::format::{
    GAP_SCHEMA_NAME, GAP_TOPIC, LOGGER_METADATA, LoggerMetadata, MESSAGE_ENCODING, Recorded,
    RecordingGap, TYPE_NAME_KEY,
};

/// `Recording`, with a list of messages per topic of the table.
macro_rules! recording {
    ($($(#[$doc:meta])* $field:ident: $ty:ty = $spec:ident $body:tt),* $(,)?) => {
        /// A recording read back: a list of messages per topic of the table
        /// (named after its entry), the gap records and the metadata.
        #[derive(Debug, Clone, Default)]
        pub struct Recording {
            $(
                #[doc = concat!(
                    "Every message on the `", stringify!($field), "` topic, in file order ",
                    "(on a per-slot topic, every slot's)."
                )]
                pub $field: Vec<$ty>,
            )*
            /// The gap records: ticks the recording does not have, and why.
            pub gaps: Vec<RecordingGap>,
            /// The logger's closing record, if the file has one (in a merged
            /// recording: the totals over its parts).
            pub logger: Option<LoggerMetadata>,
            /// Other metadata records by name (e.g.
            /// [`RUN_METADATA`](crate::RUN_METADATA), and in a merged
            /// recording each part's as `<name>.part<NN>`).
            pub metadata: BTreeMap<String, BTreeMap<String, String>>,
            /// The file does not end with its footer and end magic (a writer
            /// killed mid-run): what was read is everything up to the cut.
            pub torn_tail: bool,
            /// The error reading stopped at, if it stopped at one.
            pub tail_error: Option<String>,
            /// Messages on topics this version does not know.
            pub unknown_messages: u64,
            /// The earliest and latest `log_time` of its messages, ns since
            /// the Unix epoch (the run's wall-clock date; not data).
            pub log_time_range_ns: Option<(u64, u64)>,
        }

        impl Recording {
            /// Decodes a message of a table topic into its list; false if
            /// `topic` is none of the table's.
            fn push_topic(
                &mut self,
                topic: &str,
                sequence: u32,
                data: &[u8],
            ) -> Result<bool, RecordingError> {
                $(
                    if topic == <$ty as Topic>::SPEC.name {
                        self.$field.push(decode(topic, sequence, data)?);
                        return Ok(true);
                    }
                )*
                Ok(false)
            }

            /// Empties every topic's message list.
            fn clear_messages(&mut self) {
                $(self.$field.clear();)*
            }

            /// The layout (iceoryx2 type name) this version reads on a
            /// table topic or the gap channel.
            fn expected_type_name(topic: &str) -> Option<&'static str> {
                $(
                    if topic == <$ty as Topic>::SPEC.name {
                        return Some(<$ty as Recorded>::wire_type_name());
                    }
                )*
                (topic == GAP_TOPIC).then_some(GAP_SCHEMA_NAME)
            }
        }
    };
}

rig_msgs::for_each_topic!(recording);

/// How a linear read of a recording ended.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub(crate) struct ReadEnd {
    /// No footer, no end magic, or stopped at an error.
    pub(crate) torn: bool,
    pub(crate) tail_error: Option<String>,
}

/// Reads `bytes` linearly, records inside chunks flattened, and calls `f`
/// for each; stops quietly at the first read error (a torn tail). Fails
/// only when the bytes are no MCAP at all (or `f` fails).
pub(crate) fn read_records(
    bytes: &[u8],
    f: impl FnMut(Record<'_>) -> Result<(), RecordingError>,
) -> Result<ReadEnd, RecordingError> {
    let ends_with_magic = bytes.ends_with(mcap::MAGIC);
    read_records_from(bytes, Path::new("(bytes)"), bytes.len(), ends_with_magic, f)
}

/// Opens `path` for [`read_records_from`]: the file, its length and whether
/// it ends with the MCAP magic.
pub(crate) fn open_recording(path: &Path) -> Result<(std::fs::File, usize, bool), RecordingError> {
    use std::os::unix::fs::FileExt;
    let io = |source| RecordingError::Io {
        path: path.to_owned(),
        source,
    };
    let file = std::fs::File::open(path).map_err(io)?;
    let len = file.metadata().map_err(io)?.len();
    let magic_len = mcap::MAGIC.len() as u64;
    let mut last = [0u8; 8];
    let ends_with_magic = len >= magic_len
        && file.read_exact_at(&mut last, len - magic_len).is_ok()
        && last[..] == *mcap::MAGIC;
    Ok((
        file,
        usize::try_from(len).unwrap_or(usize::MAX),
        ends_with_magic,
    ))
}

/// [`read_records`] from any source, one chunk at a time (its memory is a
/// chunk, not the file): `path` names the source in an error, `len_bytes`
/// is its length (no record is longer), `ends_with_magic` whether its last
/// bytes are the MCAP magic.
pub(crate) fn read_records_from(
    mut source: impl Read,
    path: &Path,
    len_bytes: usize,
    ends_with_magic: bool,
    mut f: impl FnMut(Record<'_>) -> Result<(), RecordingError>,
) -> Result<ReadEnd, RecordingError> {
    let mut reader = LinearReader::new_with_options(
        LinearReaderOptions::default()
            .with_skip_end_magic(true)
            .with_record_length_limit(len_bytes),
    );
    let mut end = ReadEnd::default();
    let mut seen_header = false;
    let mut seen_footer = false;
    loop {
        let record = match reader.next_event() {
            None => break,
            Some(Ok(LinearReadEvent::ReadRequest(need))) => {
                let buf = reader.insert(need);
                let n = read_some(&mut source, buf).map_err(|source| RecordingError::Io {
                    path: path.to_owned(),
                    source,
                })?;
                reader.notify_read(n);
                continue;
            }
            Some(Ok(LinearReadEvent::Record { data, opcode })) => mcap::parse_record(opcode, data),
            Some(Err(e)) => Err(e),
        };
        let record = match record {
            Ok(record) => record,
            // Not even a header: this is no MCAP (a file cut before its
            // first record is just empty).
            Err(e) if !seen_header && !matches!(e, mcap::McapError::UnexpectedEof) => {
                return Err(RecordingError::NotMcap(e));
            }
            Err(e) => {
                end.tail_error = Some(e.to_string());
                break;
            }
        };
        match &record {
            Record::Header(_) => seen_header = true,
            Record::Footer(_) => seen_footer = true,
            _ => {}
        }
        f(record)?;
    }
    end.torn = end.tail_error.is_some() || !seen_footer || !ends_with_magic;
    Ok(end)
}

/// Reads into `buf` until it is full or the source ends (a short read is
/// no end of file).
fn read_some(source: &mut impl Read, buf: &mut [u8]) -> std::io::Result<usize> {
    let mut n = 0;
    while n < buf.len() {
        match source.read(&mut buf[n..]) {
            Ok(0) => break,
            Ok(k) => n += k,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(n)
}

impl Recording {
    /// Reads a recording, tolerating a torn tail.
    pub fn read(path: impl AsRef<Path>) -> Result<Recording, RecordingError> {
        let path = path.as_ref();
        let bytes = std::fs::read(path).map_err(|source| RecordingError::Io {
            path: path.to_owned(),
            source,
        })?;
        Self::from_bytes(&bytes)
    }

    /// Reads a recording from its bytes, tolerating a torn tail.
    pub fn from_bytes(bytes: &[u8]) -> Result<Recording, RecordingError> {
        let mut decoder = Decoder::default();
        let end = read_records(bytes, |record| decoder.record(record).map(drop))?;
        Ok(decoder.end(end))
    }

    /// Reads a recording as a stream, tolerating a torn tail like
    /// [`Self::read`], and holds no more than a batch of its messages:
    /// `f` sees each batch of up to `batch_messages` messages in file
    /// order, as a `Recording` of those messages per topic. Returns the rest
    /// with no message lists: gaps, logger and other metadata, torn tail,
    /// counts and log times.
    pub fn stream(
        path: impl AsRef<Path>,
        batch_messages: usize,
        mut f: impl FnMut(&Recording) -> Result<(), RecordingError>,
    ) -> Result<Recording, RecordingError> {
        let path = path.as_ref();
        let (file, len_bytes, ends_with_magic) = open_recording(path)?;
        let source = std::io::BufReader::with_capacity(1 << 16, file);
        let mut decoder = Decoder::default();
        let mut batch = 0;
        let end = read_records_from(source, path, len_bytes, ends_with_magic, |record| {
            if decoder.record(record)? {
                batch += 1;
                if batch >= batch_messages {
                    f(&decoder.out)?;
                    decoder.out.clear_messages();
                    batch = 0;
                }
            }
            Ok(())
        })?;
        f(&decoder.out)?;
        decoder.out.clear_messages();
        Ok(decoder.end(end))
    }

    /// Decodes a message into its list; true if it was a table topic's.
    fn push(&mut self, topic: &str, sequence: u32, data: &[u8]) -> Result<bool, RecordingError> {
        if topic == GAP_TOPIC {
            self.gaps.push(decode(topic, sequence, data)?);
        } else if self.push_topic(topic, sequence, data)? {
            return Ok(true);
        } else {
            self.unknown_messages += 1;
        }
        Ok(false)
    }
}

/// Records decoded into a [`Recording`], one at a time.
#[derive(Default)]
struct Decoder {
    out: Recording,
    topics: BTreeMap<u16, String>,
}

impl Decoder {
    /// Takes in a record; true if it was a message of a table topic.
    fn record(&mut self, record: Record<'_>) -> Result<bool, RecordingError> {
        let out = &mut self.out;
        match record {
            Record::Channel(channel) => {
                if channel.message_encoding != MESSAGE_ENCODING {
                    return Err(RecordingError::Encoding {
                        topic: channel.topic,
                        encoding: channel.message_encoding,
                    });
                }
                // CDR carries no field names: a layout this version
                // does not know cannot be read, only refused.
                if let Some(expected) = Recording::expected_type_name(&channel.topic) {
                    let found = channel.metadata.get(TYPE_NAME_KEY);
                    if found.map(String::as_str) != Some(expected) {
                        return Err(RecordingError::Layout {
                            topic: channel.topic,
                            found: found.cloned().unwrap_or_else(|| "no type name".to_owned()),
                            expected,
                        });
                    }
                }
                self.topics.insert(channel.id, channel.topic);
            }
            Record::Message { header, data } => {
                let topic = self
                    .topics
                    .get(&header.channel_id)
                    .ok_or(RecordingError::UnknownChannel(header.channel_id))?;
                let table = out.push(topic, header.sequence, &data)?;
                let (first, last) = out
                    .log_time_range_ns
                    .get_or_insert((header.log_time, header.log_time));
                *first = (*first).min(header.log_time);
                *last = (*last).max(header.log_time);
                return Ok(table);
            }
            Record::Metadata(metadata) => {
                if metadata.name == LOGGER_METADATA {
                    out.logger = Some(LoggerMetadata::from_metadata(&metadata.metadata));
                } else {
                    out.metadata.insert(metadata.name, metadata.metadata);
                }
            }
            _ => {}
        }
        Ok(false)
    }

    fn end(mut self, end: ReadEnd) -> Recording {
        self.out.torn_tail = end.torn;
        self.out.tail_error = end.tail_error;
        self.out
    }
}

#[cfg(test)]
mod tests {
    use std::io::{Cursor, Write};

    use rig_msgs::topics;
    use rig_msgs::{BrakeSelect, RunControl, status};

    use super::*;
    use crate::testing::{WALL_START_NS, actuator, emulator, raw_messages, sensor, write_run};
    use crate::{RUN_METADATA, RecordingWriter, TopicCounts, gap_reason};

    /// A file with one channel, `topic` with `encoding` and `type_name`.
    fn one_channel(topic: &str, encoding: &str, type_name: &str) -> Vec<u8> {
        let mut writer = mcap::Writer::new(Cursor::new(Vec::new())).expect("writer");
        let schema = writer
            .add_schema("s", "ros2msg", b"uint64 tick\n")
            .expect("schema");
        let metadata = BTreeMap::from([(TYPE_NAME_KEY.to_owned(), type_name.to_owned())]);
        writer
            .add_channel(schema, topic, encoding, &metadata)
            .expect("channel");
        writer.finish().expect("finish");
        writer.into_inner().into_inner()
    }

    #[test]
    fn a_channel_of_another_layout_or_the_old_json_encoding_is_refused_by_name() {
        let err = Recording::from_bytes(&one_channel(
            topics::HEARTBEAT.name,
            "cdr",
            "rigstack::Heartbeat/2",
        ))
        .expect_err("another layout");
        assert_eq!(
            err.to_string(),
            "channel `rigstack/heartbeat` carries `rigstack::Heartbeat/2`, but this version \
             reads `rigstack::Heartbeat/3` there (another message layout)"
        );
        let err =
            Recording::from_bytes(&one_channel(topics::SENSOR.name, "json", "")).expect_err("JSON");
        assert!(
            err.to_string()
                .contains("message encoding `json`, expected `cdr`"),
            "{err}"
        );
        let rec = Recording::from_bytes(&one_channel("other/topic", "cdr", "x"))
            .expect("an unknown topic is no error");
        assert_eq!(rec.unknown_messages, 0);
    }

    #[test]
    fn a_finished_recording_reads_back_every_message_and_the_logger_counts() {
        let bytes = write_run(500, 100, None);
        let rec = Recording::from_bytes(&bytes).expect("reads");
        assert!(!rec.torn_tail, "{:?}", rec.tail_error);
        assert_eq!(rec.sensor.len(), 501);
        assert_eq!(
            rec.sensor[..500],
            (0..500).map(sensor).collect::<Vec<_>>()[..]
        );
        assert_eq!(
            rec.sensor[500].status & status::RUN_COMPLETE,
            status::RUN_COMPLETE
        );
        assert_eq!(rec.emulator, (0..500).map(emulator).collect::<Vec<_>>());
        assert_eq!(rec.actuator, (0..500).map(actuator).collect::<Vec<_>>());
        assert_eq!(rec.brake.len(), 500);
        assert_eq!(rec.sequence.len(), 500);
        assert_eq!(rec.safety.len(), 500);
        assert_eq!(rec.heartbeat.len(), 500);
        assert_eq!(
            rec.run_control,
            vec![RunControl {
                sequence: 1,
                command: 1,
                ..RunControl::default()
            }]
        );
        let logger = rec.logger.expect("logger metadata");
        assert_eq!(logger.end, "run_complete");
        assert_eq!(
            logger.topics[topics::SENSOR.name],
            TopicCounts {
                messages: 501,
                lost: 0,
                unrecorded: 0,
            }
        );
        assert_eq!(rec.metadata[RUN_METADATA]["scenario"], "abs-stop");
    }

    #[test]
    fn a_file_cut_in_the_middle_reads_its_complete_chunks_and_reports_the_torn_tail() {
        let bytes = write_run(1000, 50, None);
        let whole = Recording::from_bytes(&bytes).expect("reads");
        for cut in [
            bytes.len() / 2,
            bytes.len() / 3,
            bytes.len() - 100,
            40,
            8,
            3,
            0,
        ] {
            let torn = Recording::from_bytes(&bytes[..cut]).expect("a torn file still reads");
            assert!(torn.torn_tail, "cut at {cut}");
            if cut <= bytes.len() / 2 {
                assert!(torn.logger.is_none(), "cut at {cut}");
            } else {
                // Cut in the summary: every message is there, the footer is not.
                assert_eq!(torn.sensor.len(), whole.sensor.len());
                assert!(torn.logger.is_some());
            }
            assert!(torn.sensor.len() <= whole.sensor.len());
            // What was read is a prefix of the run, tick by tick.
            assert_eq!(
                torn.sensor[..],
                whole.sensor[..torn.sensor.len()],
                "cut at {cut}"
            );
            assert_eq!(
                torn.actuator[..],
                whole.actuator[..torn.actuator.len()],
                "cut at {cut}"
            );
            if cut == bytes.len() / 2 {
                assert!(
                    torn.sensor.len() >= 400 && torn.sensor.len() < 600,
                    "{} frames",
                    torn.sensor.len()
                );
            }
        }
    }

    #[test]
    fn a_file_that_is_no_mcap_is_an_error() {
        let err = Recording::from_bytes(b"this is not an MCAP file at all").expect_err("not MCAP");
        assert!(matches!(err, RecordingError::NotMcap(_)), "{err}");
        let path =
            std::env::temp_dir().join(format!("rig-recording-missing-{}.mcap", std::process::id()));
        assert!(matches!(
            Recording::read(&path),
            Err(RecordingError::Io { .. })
        ));
    }

    #[test]
    fn recordings_read_from_a_file_path() {
        let path = std::env::temp_dir().join(format!("rig-recording-{}.mcap", std::process::id()));
        let mut writer = RecordingWriter::create(&path, WALL_START_NS).expect("create");
        for tick in 0..20 {
            writer.write(&sensor(tick)).expect("write");
        }
        let mut file = writer.finish().expect("finish");
        file.flush().expect("flush");
        drop(file);
        let rec = Recording::read(&path);
        let _ = std::fs::remove_file(&path);
        let rec = rec.expect("reads");
        assert_eq!(rec.sensor.len(), 20);
        assert!(!rec.torn_tail);
    }

    #[test]
    fn gap_records_and_brake_selections_round_trip_through_a_recording() {
        let mut writer =
            RecordingWriter::new(Cursor::new(Vec::new()), WALL_START_NS).expect("writer");
        writer.write(&sensor(0)).expect("write");
        let select = BrakeSelect {
            sequence: 3,
            from_tick: 120,
            active_slot: 1,
            standby_slot: 0,
            ..BrakeSelect::default()
        };
        writer.write(&select).expect("write");
        let gap = RecordingGap::new(topics::ACTUATOR.name, 4, 9, gap_reason::NOT_RECEIVED);
        writer.write_gap(&gap).expect("write gap");
        let bytes = writer.finish().expect("finish").into_inner();
        let rec = Recording::from_bytes(&bytes).expect("reads");
        assert_eq!(rec.brake_select, vec![select]);
        assert_eq!(rec.gaps, vec![gap.clone()]);
        assert_eq!(gap.missing_ticks, 6);
        assert_eq!(rec.unknown_messages, 0);
        let raw = raw_messages(&bytes);
        assert!(raw.iter().any(|m| m.0 == GAP_TOPIC && m.1 == 4));
        assert!(
            raw.iter()
                .any(|m| m.0 == topics::BRAKE_SELECT.name && m.1 == 3)
        );
    }

    #[test]
    fn messages_on_a_topic_outside_the_table_are_counted_not_decoded() {
        let mut writer = mcap::Writer::new(Cursor::new(Vec::new())).expect("writer");
        let channel = writer
            .add_channel(
                0,
                "rigstack/not_a_topic",
                MESSAGE_ENCODING,
                &BTreeMap::new(),
            )
            .expect("channel");
        for sequence in 0..3 {
            writer
                .write_to_known_channel(
                    &mcap::records::MessageHeader {
                        channel_id: channel,
                        sequence,
                        log_time: 0,
                        publish_time: 0,
                    },
                    b"{\"anything\": 1}",
                )
                .expect("write");
        }
        writer.finish().expect("finish");
        let bytes = writer.into_inner().into_inner();
        let rec = Recording::from_bytes(&bytes).expect("reads");
        assert_eq!(rec.unknown_messages, 3);
        assert!(rec.sensor.is_empty() && rec.gaps.is_empty());
    }
}
