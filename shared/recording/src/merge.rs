//! Merging the parts of a run's recording ([`merge_segments`]): one
//! well-formed recording with every message of every part and a gap record
//! for every tick no part has (see [`format`](mod@crate::format), "Segments").

use std::collections::{BTreeMap, BTreeSet};
use std::fs::File;
use std::io::{BufWriter, Seek, Write};
use std::path::{Path, PathBuf};

use mcap::records::{MessageHeader, Record};
use serde::{Deserialize, Serialize};

use rig_msgs::topics;

use crate::RecordingError;
use crate::format::{
    GAP_ALL_TOPICS, GAP_TOPIC, LOGGER_METADATA, LoggerMetadata, Metadata, NANOS_PER_SECOND,
    OFFERED_QOS_PROFILES, QOS_KEY, RecordingGap, TICK_TOPICS, gap_reason, log_time_ns,
    part_metadata_name,
};
use crate::reader::{ReadEnd, open_recording, read_records, read_records_from};
use crate::tick_ranges::TickRanges;
use crate::writer::{add_gap_channel, mcap_writer, write_gap_record};

/// The parts in `out_dir` (`recording.part<NN>.mcap`), in part order.
pub fn find_parts(out_dir: &Path) -> Result<Vec<PathBuf>, RecordingError> {
    let io = |source| RecordingError::Io {
        path: out_dir.to_owned(),
        source,
    };
    let mut parts = Vec::new();
    for entry in std::fs::read_dir(out_dir).map_err(io)? {
        let entry = entry.map_err(io)?;
        let name = entry.file_name();
        let index = name
            .to_str()
            .and_then(|n| n.strip_prefix("recording.part"))
            .and_then(|n| n.strip_suffix(".mcap"))
            .filter(|n| !n.is_empty() && n.bytes().all(|b| b.is_ascii_digit()))
            .and_then(|n| n.parse::<usize>().ok());
        if let Some(index) = index {
            parts.push((index, entry.path()));
        }
    }
    parts.sort();
    Ok(parts.into_iter().map(|(_, path)| path).collect())
}

/// What [`merge_segments`] did.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct MergeReport {
    /// Parts read.
    pub parts: usize,
    /// Indices of the parts that were torn (their logger was killed).
    pub torn_parts: Vec<usize>,
    /// Every gap record of the merged recording: the parts' own and the
    /// ones the merge added, in file order.
    pub gaps: Vec<RecordingGap>,
    /// Messages written (gap records included).
    pub messages: u64,
}

/// What the first, reading pass over a part found.
#[derive(Debug, Default)]
struct PartScan {
    end: ReadEnd,
    /// Ticks present, per tick topic.
    ticks: BTreeMap<&'static str, TickRanges>,
    /// The part's own gap records, and the ticks they cover per topic.
    gaps: Vec<RecordingGap>,
    gapped: BTreeMap<String, TickRanges>,
    /// Its metadata records, in file order.
    metadata: Vec<Metadata>,
    /// Messages per topic.
    messages: BTreeMap<String, u64>,
    /// Its log times, from its sensor frames.
    clock: Option<LogClock>,
}

/// How a part's log times follow its ticks: `start_ns + tick * ns_per_tick`
/// (the recording format's log time).
#[derive(Debug, Clone, Copy)]
struct LogClock {
    start_ns: u64,
    ns_per_tick: f64,
}

impl PartScan {
    fn logger(&self) -> Option<&Metadata> {
        self.metadata
            .iter()
            .rev()
            .find(|m| m.name == LOGGER_METADATA)
    }
}

/// A part to read: its file, or none (a missing part, read as empty).
#[derive(Clone, Copy)]
enum Part<'a> {
    File(&'a Path),
    Missing,
}

impl Part<'_> {
    /// [`read_records`] through the part's file, a chunk at a time: the
    /// merge never holds a whole part.
    fn read(
        self,
        f: impl FnMut(Record<'_>) -> Result<(), RecordingError>,
    ) -> Result<ReadEnd, RecordingError> {
        match self {
            Part::Missing => read_records(&[], f),
            Part::File(path) => {
                let (file, len_bytes, ends_with_magic) = open_recording(path)?;
                let source = std::io::BufReader::with_capacity(1 << 16, file);
                read_records_from(source, path, len_bytes, ends_with_magic, f)
            }
        }
    }
}

fn scan_part(part: Part<'_>) -> Result<PartScan, RecordingError> {
    /// The fields every tick topic's payload starts with.
    #[derive(Deserialize)]
    struct Stamp {
        tick: u64,
        time_s: f64,
    }
    let mut scan = PartScan::default();
    let mut topics: BTreeMap<u16, String> = BTreeMap::new();
    scan.end = part.read(|record| {
        match record {
            Record::Channel(channel) => {
                topics.insert(channel.id, channel.topic);
            }
            Record::Message { header, data } => {
                let topic = topics
                    .get(&header.channel_id)
                    .ok_or(RecordingError::UnknownChannel(header.channel_id))?;
                *scan.messages.entry(topic.clone()).or_default() += 1;
                let decode_error = |source| RecordingError::Decode {
                    topic: topic.clone(),
                    sequence: header.sequence,
                    source,
                };
                if let Some(&tick_topic) = TICK_TOPICS.iter().find(|t| **t == topic.as_str()) {
                    let stamp: Stamp = rig_cdr::decode_prefix(&data).map_err(decode_error)?;
                    scan.ticks.entry(tick_topic).or_default().insert(stamp.tick);
                    if tick_topic == topics::SENSOR.name && stamp.tick > 0 {
                        scan.clock = Some(LogClock {
                            start_ns: header.log_time.saturating_sub(log_time_ns(stamp.time_s)),
                            ns_per_tick: stamp.time_s * NANOS_PER_SECOND / stamp.tick as f64,
                        });
                    }
                } else if topic == GAP_TOPIC {
                    let gap: RecordingGap = rig_cdr::decode(&data).map_err(decode_error)?;
                    if gap.missing_ticks > 0 {
                        scan.gapped
                            .entry(gap.topic.clone())
                            .or_default()
                            .insert_range(gap.first_missing_tick, gap.last_missing_tick);
                    }
                    scan.gaps.push(gap);
                }
            }
            Record::Metadata(metadata) => scan.metadata.push(metadata),
            _ => {}
        }
        Ok(())
    })?;
    Ok(scan)
}

/// The second pass over a part: copies its schemas, channels and messages
/// (up to the same point the first pass reached) into `writer`. Returns
/// the messages copied per topic and the latest `log_time`.
/// How many messages the merge copies between two looks at its `cut`: a
/// few milliseconds' work.
const CUT_CHECK_MESSAGES: u64 = 4096;

fn copy_part<W: Write + Seek>(
    part: Part<'_>,
    writer: &mut mcap::Writer<W>,
    cut: &dyn Fn() -> bool,
) -> Result<(BTreeMap<String, u64>, u64), RecordingError> {
    let mut schemas: BTreeMap<u16, u16> = BTreeMap::new();
    let mut channels: BTreeMap<u16, (u16, String)> = BTreeMap::new();
    let mut counts: BTreeMap<String, u64> = BTreeMap::new();
    let mut last_log_time = 0;
    part.read(|record| {
        match record {
            // The writer coalesces identical schemas and channels, so the
            // parts of one logger build share them.
            Record::Schema { header, data } => {
                let id = writer.add_schema(&header.name, &header.encoding, &data)?;
                schemas.insert(header.id, id);
            }
            Record::Channel(channel) => {
                let schema_id = match channel.schema_id {
                    0 => 0,
                    id => *schemas.get(&id).ok_or(RecordingError::UnknownSchema {
                        topic: channel.topic.clone(),
                        schema_id: id,
                    })?,
                };
                // Parts of a logger from before the `ros2` profile lack the
                // QoS key the merged file's profile requires.
                let mut metadata = channel.metadata;
                metadata
                    .entry(QOS_KEY.to_owned())
                    .or_insert_with(|| OFFERED_QOS_PROFILES.to_owned());
                let id = writer.add_channel(
                    schema_id,
                    &channel.topic,
                    &channel.message_encoding,
                    &metadata,
                )?;
                channels.insert(channel.id, (id, channel.topic));
            }
            Record::Message { header, data } => {
                let (id, topic) = channels
                    .get(&header.channel_id)
                    .ok_or(RecordingError::UnknownChannel(header.channel_id))?;
                writer.write_to_known_channel(
                    &MessageHeader {
                        channel_id: *id,
                        ..header
                    },
                    &data,
                )?;
                let copied = counts.entry(topic.clone()).or_default();
                *copied += 1;
                if copied.is_multiple_of(CUT_CHECK_MESSAGES) && cut() {
                    return Err(RecordingError::MergeCut);
                }
                last_log_time = last_log_time.max(header.log_time);
            }
            _ => {}
        }
        Ok(())
    })?;
    Ok((counts, last_log_time))
}

/// Merges the parts a run's logger incarnations wrote (in order; a torn
/// part, whose logger was killed, counts up to its last complete chunk)
/// into one well-formed recording `out`:
///
/// - every message of every part, in order, on the same channels and
///   schemas;
/// - a gap record ([`GAP_TOPIC`]) for each run of ticks of a tick topic
///   that no part has and no part's own gap record covers: between two
///   parts with the reason [`gap_reason::TORN`] or
///   [`gap_reason::RESTARTED`] after the earlier one, inside a part
///   [`gap_reason::NOT_RECEIVED`]; the ticks a final torn part had begun on
///   other topics; and one [`GAP_ALL_TOPICS`] record for a torn part whose
///   loss shows as no tick range, and always for a final torn part (the
///   rest of its run is not recorded);
/// - each part's metadata records as `<name>.part<NN>` (the first part's
///   also under their own names, e.g. [`RUN_METADATA`](crate::RUN_METADATA)), each logger's
///   closing record as `rigstack.logger.part<NN>` (made up from what was
///   read for a torn part) with `part.file`, `part.torn`,
///   `part.message_count` and `part.tail_error`; and a merged
///   [`LOGGER_METADATA`] record: messages per topic as written, lost per
///   topic the parts' losses plus the gap records' ticks, `end` the last
///   part's (`torn` if it was), `parts`, `torn_parts` and `gaps`.
///
/// A missing part file counts as an empty torn part. It reads one part at a
/// time, twice, a chunk at a time (its memory does not grow with the
/// parts' length, only with their gaps and chunks' index), and writes
/// `out` through a temporary file renamed into place.
pub fn merge_segments(parts: &[PathBuf], out: &Path) -> Result<MergeReport, RecordingError> {
    merge_segments_until(parts, out, &|| false)
}

/// [`merge_segments`], looking at `cut` before each part and every
/// 4096 messages of a topic: once it says true the merge
/// stops with [`RecordingError::MergeCut`], `out` is not written (its
/// temporary file removed) and the parts are as they were.
pub fn merge_segments_until(
    parts: &[PathBuf],
    out: &Path,
    cut: &dyn Fn() -> bool,
) -> Result<MergeReport, RecordingError> {
    if parts.iter().any(|p| same_path(p, out)) {
        return Err(RecordingError::MergeIntoPart(out.to_owned()));
    }
    let mut tmp_name = out.as_os_str().to_owned();
    tmp_name.push(".merging");
    let tmp = PathBuf::from(tmp_name);
    let io = |path: &Path| {
        let path = path.to_owned();
        move |source| RecordingError::Io { path, source }
    };
    let file = File::create(&tmp).map_err(io(&tmp))?;
    let result = merge_into(parts, BufWriter::new(file), &tmp, cut);
    let report = match result {
        Ok(report) => report,
        Err(e) => {
            let _ = std::fs::remove_file(&tmp);
            return Err(e);
        }
    };
    std::fs::rename(&tmp, out).map_err(io(out))?;
    // The rename itself durable before the caller removes the parts: a
    // power loss then leaves the merged file or the parts, never neither.
    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        File::open(dir)
            .and_then(|d| d.sync_all())
            .map_err(io(dir))?;
    }
    Ok(report)
}

fn same_path(a: &Path, b: &Path) -> bool {
    a == b
        || matches!(
            (std::fs::canonicalize(a), std::fs::canonicalize(b)),
            (Ok(a), Ok(b)) if a == b
        )
}

/// The merge's running state across parts.
#[derive(Default)]
struct MergeState {
    /// Per tick topic: the ticks the merged file has so far, as messages or
    /// gap records.
    covered: BTreeMap<&'static str, TickRanges>,
    clock: Option<LogClock>,
    last_log_time: u64,
    gaps: Vec<RecordingGap>,
    messages: BTreeMap<String, u64>,
    lost: BTreeMap<String, u64>,
    unrecorded: BTreeMap<String, u64>,
    /// Metadata names already written under their own name.
    named: BTreeSet<String>,
}

impl MergeState {
    fn gap_log_time(&self, tick: u64) -> u64 {
        self.clock.map_or(self.last_log_time, |c| {
            c.start_ns + (tick as f64 * c.ns_per_tick).round() as u64
        })
    }

    fn last_tick(&self) -> Option<u64> {
        self.covered.values().filter_map(TickRanges::last).max()
    }

    /// A gap the merge adds is a loss of its topic (the parts' own gap
    /// records are in their loggers' counts).
    fn count_lost(&mut self, gap: &RecordingGap) {
        if gap.topic != GAP_ALL_TOPICS {
            *self.lost.entry(gap.topic.clone()).or_default() += gap.missing_ticks;
        }
    }
}

fn merge_into(
    parts: &[PathBuf],
    out: BufWriter<File>,
    out_path: &Path,
    cut: &dyn Fn() -> bool,
) -> Result<MergeReport, RecordingError> {
    let mut writer = mcap_writer(out)?;
    let gap_channel = add_gap_channel(&mut writer)?;
    let mut state = MergeState::default();
    let mut torn_parts = Vec::new();
    let mut logger_topics: BTreeSet<String> = BTreeSet::new();
    let mut cpu_ns: Option<u64> = None;
    let mut end = String::new();
    let mut previous_torn: Option<bool> = None;
    let mut gap_records = 0u64;

    for (index, path) in parts.iter().enumerate() {
        if cut() {
            return Err(RecordingError::MergeCut);
        }
        let part = match std::fs::metadata(path) {
            Ok(_) => Part::File(path),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                tracing::warn!(part = %path.display(), "recording part missing: merged as empty and torn");
                Part::Missing
            }
            Err(source) => {
                return Err(RecordingError::Io {
                    path: path.clone(),
                    source,
                });
            }
        };
        let scan = scan_part(part)?;
        if scan.end.torn {
            torn_parts.push(index);
        }
        state.clock = scan.clock.or(state.clock);

        for metadata in scan.metadata.iter().filter(|m| m.name != LOGGER_METADATA) {
            if state.named.insert(metadata.name.clone()) {
                writer.write_metadata(metadata)?;
            }
            writer.write_metadata(&Metadata {
                name: part_metadata_name(&metadata.name, index),
                metadata: metadata.metadata.clone(),
            })?;
        }

        // The ticks before and inside this part that nothing covers.
        let boundary_reason = match previous_torn {
            None => gap_reason::NOT_RECEIVED,
            Some(true) => gap_reason::TORN,
            Some(false) => gap_reason::RESTARTED,
        };
        let last_before = state.last_tick();
        let mut new_gaps = Vec::new();
        for topic in TICK_TOPICS {
            let Some(present) = scan.ticks.get(topic) else {
                continue;
            };
            let (Some(first_here), Some(last_here)) = (present.first(), present.last()) else {
                continue;
            };
            let before = state.covered.get(topic).and_then(TickRanges::last);
            let mut known = state.covered.get(topic).cloned().unwrap_or_default();
            known.union(present);
            if let Some(gapped) = scan.gapped.get(topic) {
                known.union(gapped);
            }
            for (first, last) in known.missing(0, last_here) {
                let between = before.is_none_or(|b| first > b) && last < first_here;
                let reason = if between {
                    boundary_reason
                } else {
                    gap_reason::NOT_RECEIVED
                };
                new_gaps.push(RecordingGap::new(topic, first, last, reason));
            }
        }
        if previous_torn == Some(true) && !new_gaps.iter().any(|g| g.reason == gap_reason::TORN) {
            new_gaps.push(torn_marker(last_before.map_or(0, |l| l + 1)));
        }
        for gap in &new_gaps {
            let log_time = state.gap_log_time(gap.first_missing_tick);
            write_gap_record(&mut writer, gap_channel, gap, log_time)?;
            state.count_lost(gap);
        }
        gap_records += new_gaps.len() as u64;

        let (copied, last_log_time) = copy_part(part, &mut writer, cut)?;
        state.last_log_time = state.last_log_time.max(last_log_time);
        for (topic, n) in &copied {
            *state.messages.entry(topic.clone()).or_default() += n;
        }
        gap_records += copied.get(GAP_TOPIC).copied().unwrap_or(0);

        // Losses: a closed part's logger counted its own; a torn part's
        // are its gap records that survived.
        let part_logger = match scan.logger() {
            Some(record) => LoggerMetadata::from_metadata(&record.metadata),
            None => {
                let mut made_up = LoggerMetadata {
                    end: "torn".to_owned(),
                    ..LoggerMetadata::default()
                };
                for (topic, n) in scan.messages.iter().filter(|(t, _)| *t != GAP_TOPIC) {
                    made_up.topics.entry(topic.clone()).or_default().messages = *n;
                }
                for gap in &scan.gaps {
                    made_up.topics.entry(gap.topic.clone()).or_default().lost += gap.missing_ticks;
                }
                made_up.topics.remove(GAP_ALL_TOPICS);
                made_up
            }
        };
        for (topic, counts) in &part_logger.topics {
            logger_topics.insert(topic.clone());
            *state.lost.entry(topic.clone()).or_default() += counts.lost;
            *state.unrecorded.entry(topic.clone()).or_default() += counts.unrecorded;
        }
        if let Some(ns) = part_logger.cpu_ns {
            *cpu_ns.get_or_insert(0) += ns;
        }
        end = if scan.end.torn {
            "torn".to_owned()
        } else {
            part_logger.end.clone()
        };
        let mut part_record = part_logger.to_metadata();
        part_record.name = part_metadata_name(LOGGER_METADATA, index);
        part_record.metadata.extend([
            ("part.file".to_owned(), path.display().to_string()),
            ("part.torn".to_owned(), scan.end.torn.to_string()),
            (
                "part.message_count".to_owned(),
                copied.values().sum::<u64>().to_string(),
            ),
            (
                "part.tail_error".to_owned(),
                scan.end.tail_error.clone().unwrap_or_default(),
            ),
        ]);
        writer.write_metadata(&part_record)?;

        for (topic, present) in &scan.ticks {
            state.covered.entry(topic).or_default().union(present);
        }
        for topic in TICK_TOPICS {
            if let Some(gapped) = scan.gapped.get(topic) {
                state.covered.entry(topic).or_default().union(gapped);
            }
        }
        for gap in &new_gaps {
            if let Some(topic) = TICK_TOPICS.iter().find(|t| **t == gap.topic) {
                state
                    .covered
                    .entry(topic)
                    .or_default()
                    .insert_range(gap.first_missing_tick, gap.last_missing_tick);
            }
        }
        state.gaps.extend(new_gaps);
        state.gaps.extend(scan.gaps);
        previous_torn = Some(scan.end.torn);
    }

    // A final torn part: the ticks it had begun on some topics but not on
    // others, and a marker for the rest of the run, which no part has.
    if previous_torn == Some(true) {
        let last_tick = state.last_tick();
        let mut tail = Vec::new();
        if let Some(last_tick) = last_tick {
            for topic in TICK_TOPICS {
                if let Some(last) = state.covered.get(topic).and_then(TickRanges::last)
                    && last < last_tick
                {
                    tail.push(RecordingGap::new(
                        topic,
                        last + 1,
                        last_tick,
                        gap_reason::TORN,
                    ));
                }
            }
        }
        tail.push(torn_marker(last_tick.map_or(0, |t| t + 1)));
        for gap in &tail {
            write_gap_record(&mut writer, gap_channel, gap, state.last_log_time)?;
            state.count_lost(gap);
        }
        gap_records += tail.len() as u64;
        state.gaps.extend(tail);
    }

    let mut merged = LoggerMetadata {
        end,
        cpu_ns,
        ..LoggerMetadata::default()
    };
    for topic in logger_topics
        .iter()
        .chain(state.messages.keys())
        .filter(|t| *t != GAP_TOPIC && *t != GAP_ALL_TOPICS)
    {
        let counts = merged.topics.entry(topic.clone()).or_default();
        counts.messages = state.messages.get(topic).copied().unwrap_or(0);
        counts.lost = state.lost.get(topic).copied().unwrap_or(0);
        counts.unrecorded = state.unrecorded.get(topic).copied().unwrap_or(0);
    }
    let mut record = merged.to_metadata();
    record.metadata.extend([
        ("parts".to_owned(), parts.len().to_string()),
        ("torn_parts".to_owned(), torn_parts.len().to_string()),
        ("gaps".to_owned(), gap_records.to_string()),
    ]);
    writer.write_metadata(&record)?;
    let io_error = |source| RecordingError::Io {
        path: out_path.to_owned(),
        source,
    };
    writer.finish()?;
    writer
        .into_inner()
        .into_inner()
        .map_err(|e| io_error(e.into_error()))?
        .sync_all()
        .map_err(io_error)?;
    let messages = state.messages.values().sum::<u64>() + gap_records
        - state.messages.get(GAP_TOPIC).copied().unwrap_or(0);
    Ok(MergeReport {
        parts: parts.len(),
        torn_parts,
        gaps: state.gaps,
        messages,
    })
}

/// The record of a torn part whose loss shows as no tick range: an empty
/// range at `next`, the tick after the last the recording has.
fn torn_marker(next: u64) -> RecordingGap {
    RecordingGap {
        topic: GAP_ALL_TOPICS.to_owned(),
        first_missing_tick: next,
        last_missing_tick: next.saturating_sub(1),
        missing_ticks: 0,
        reason: gap_reason::TORN.to_owned(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::{
        TestDir, last_tick_of, profile_and_channels, raw_messages, rig_config, write_part,
        write_run,
    };
    use crate::{RUN_METADATA, Recording, TopicCounts, part_path};

    #[test]
    fn part_paths_are_numbered_and_found_in_part_order() {
        let dir = TestDir::new("find-parts");
        for index in [10, 2, 0, 1] {
            dir.write_part(index, b"");
        }
        std::fs::write(dir.0.join("recording.mcap"), b"").expect("write");
        std::fs::write(dir.0.join("recording.partXY.mcap"), b"").expect("write");
        assert_eq!(
            part_path(&dir.0, 3).file_name().and_then(|n| n.to_str()),
            Some("recording.part03.mcap")
        );
        let found = find_parts(&dir.0).expect("lists");
        assert_eq!(found, [0, 1, 2, 10].map(|i| part_path(&dir.0, i)).to_vec());
    }

    #[test]
    fn merging_one_complete_part_is_lossless() {
        let dir = TestDir::new("merge-one");
        let bytes = write_run(500, 64, None);
        let part = dir.write_part(0, &bytes);
        let out = dir.0.join("recording.mcap");
        let report = merge_segments(&[part], &out).expect("merges");
        let merged = std::fs::read(&out).expect("merged file");

        assert_eq!(
            raw_messages(&merged),
            raw_messages(&bytes),
            "same messages, in order"
        );
        assert_eq!(report.parts, 1);
        assert!(report.torn_parts.is_empty());
        assert!(report.gaps.is_empty(), "{:?}", report.gaps);
        assert_eq!(report.messages as usize, raw_messages(&bytes).len());

        let rec = Recording::from_bytes(&merged).expect("reads");
        let original = Recording::from_bytes(&bytes).expect("reads");
        assert!(!rec.torn_tail, "{:?}", rec.tail_error);
        assert!(rec.gaps.is_empty());
        assert_eq!(rec.sensor, original.sensor);
        assert_eq!(rec.metadata[RUN_METADATA], original.metadata[RUN_METADATA]);
        assert_eq!(
            rec.metadata[&part_metadata_name(RUN_METADATA, 0)],
            original.metadata[RUN_METADATA]
        );
        let logger = rec.logger.expect("merged logger record");
        assert_eq!(logger.end, "run_complete");
        assert_eq!(logger.total_lost(), 0);
        assert_eq!(logger.topics[topics::SENSOR.name].messages, 501);
        assert_eq!(logger.topics[topics::ACTUATOR.name].messages, 500);
        let part_logger = &rec.metadata[&part_metadata_name(LOGGER_METADATA, 0)];
        assert_eq!(part_logger["part.torn"], "false");
        assert_eq!(
            part_logger[&format!("{}.messages", topics::SENSOR.name)],
            "501"
        );
        // Schemas and channels as the part had them.
        let schemas = |bytes: &[u8]| {
            let mut out = BTreeMap::new();
            for m in mcap::MessageStream::new(bytes).expect("stream") {
                let m = m.expect("message");
                let schema = m.channel.schema.as_ref().expect("schema");
                out.insert(
                    m.channel.topic.clone(),
                    (
                        schema.name.clone(),
                        schema.encoding.clone(),
                        schema.data.to_vec(),
                    ),
                );
            }
            out
        };
        assert_eq!(schemas(&merged), schemas(&bytes));
        // The profile and every channel's metadata as the part had them.
        assert_eq!(profile_and_channels(&merged), profile_and_channels(&bytes));
    }

    #[test]
    fn a_merge_cut_short_writes_no_recording_and_leaves_its_parts_as_they_were() {
        let dir = TestDir::new("merge-cut");
        // Enough sensor frames that the merge looks at its cut inside the
        // part, not only before it.
        let bytes = write_run(2 * CUT_CHECK_MESSAGES, 64, None);
        let part = dir.write_part(0, &bytes);
        let out = dir.0.join("recording.mcap");
        let looks = std::cell::Cell::new(0u32);
        // Not before the part: at the first look inside it.
        let cut = || {
            looks.set(looks.get() + 1);
            looks.get() > 1
        };
        let result = merge_segments_until(std::slice::from_ref(&part), &out, &cut);
        assert!(
            matches!(result, Err(RecordingError::MergeCut)),
            "{result:?}"
        );
        assert_eq!(
            looks.get(),
            2,
            "it stopped at its first look inside the part"
        );
        assert!(!out.exists(), "no recording written");
        let mut merging = out.clone().into_os_string();
        merging.push(".merging");
        assert!(!PathBuf::from(merging).exists(), "no temporary file left");
        assert_eq!(
            std::fs::read(&part).expect("the part"),
            bytes,
            "the part as it was"
        );
        // Not cut: the same part merges whole.
        merge_segments_until(&[part], &out, &|| false).expect("merges");
        assert_eq!(
            raw_messages(&std::fs::read(&out).expect("merged")),
            raw_messages(&bytes)
        );
    }

    /// `bytes` as a logger from before the `ros2` profile wrote them: no
    /// profile, no QoS key on the channels.
    fn without_ros2_profile(bytes: &[u8]) -> Vec<u8> {
        let mut writer = mcap::WriteOptions::new()
            .create(std::io::Cursor::new(Vec::new()))
            .expect("writer");
        let mut schemas = BTreeMap::new();
        let mut channels = BTreeMap::new();
        read_records(bytes, |record| {
            match record {
                Record::Schema { header, data } => {
                    let id = writer.add_schema(&header.name, &header.encoding, &data)?;
                    schemas.insert(header.id, id);
                }
                Record::Channel(mut channel) => {
                    channel.metadata.remove(QOS_KEY);
                    let id = writer.add_channel(
                        schemas[&channel.schema_id],
                        &channel.topic,
                        &channel.message_encoding,
                        &channel.metadata,
                    )?;
                    channels.insert(channel.id, id);
                }
                Record::Message { header, data } => {
                    let channel_id = channels[&header.channel_id];
                    writer.write_to_known_channel(
                        &MessageHeader {
                            channel_id,
                            ..header
                        },
                        &data,
                    )?;
                }
                Record::Metadata(metadata) => writer.write_metadata(&metadata)?,
                _ => {}
            }
            Ok(())
        })
        .expect("copies");
        writer.finish().expect("finish");
        writer.into_inner().into_inner()
    }

    #[test]
    fn a_merged_part_from_before_the_ros2_profile_gets_the_profile_and_the_qos_key() {
        let dir = TestDir::new("merge-old");
        let bytes = write_run(300, 64, None);
        let old = without_ros2_profile(&bytes);
        let (profile, channels) = profile_and_channels(&old);
        assert_eq!(profile, "");
        assert!(channels.values().all(|m| !m.contains_key(QOS_KEY)));
        let part = dir.write_part(0, &old);
        let out = dir.0.join("recording.mcap");
        merge_segments(&[part], &out).expect("merges");
        let merged = std::fs::read(&out).expect("merged file");
        assert_eq!(raw_messages(&merged), raw_messages(&bytes));
        assert_eq!(profile_and_channels(&merged), profile_and_channels(&bytes));
    }

    #[test]
    fn merging_a_torn_part_with_the_next_keeps_its_complete_chunks_and_reports_the_gap() {
        let dir = TestDir::new("merge-torn");
        // Part 0: its logger killed at tick ~500 of 1000 (flushed every 50).
        let whole = write_part(0, 0..1000, 50, None, None);
        let torn = &whole[..whole.len() / 2];
        // Part 1: the restarted logger, from tick 1200 to the end.
        let next = write_part(1, 1200..1500, 50, None, Some("run_complete"));
        let parts = [dir.write_part(0, torn), dir.write_part(1, &next)];
        let out = dir.0.join("recording.mcap");
        let report = merge_segments(&parts, &out).expect("merges");
        let merged = std::fs::read(&out).expect("merged file");

        let torn_messages = raw_messages(torn);
        let next_messages = raw_messages(&next);
        assert!(
            torn_messages.len() > 1000,
            "the torn part has complete chunks"
        );
        // Every message of the completed chunks, then all of part 1, plus
        // the gap records between them.
        let merged_messages = raw_messages(&merged);
        let without_gaps: Vec<_> = merged_messages
            .iter()
            .filter(|m| m.0 != GAP_TOPIC)
            .cloned()
            .collect();
        assert_eq!(
            without_gaps,
            [torn_messages.clone(), next_messages].concat(),
            "every message, in order"
        );

        assert_eq!(report.parts, 2);
        assert_eq!(report.torn_parts, vec![0]);
        let expected: Vec<RecordingGap> = TICK_TOPICS
            .iter()
            .map(|topic| {
                let last = last_tick_of(&torn_messages, topic);
                RecordingGap::new(topic, last + 1, 1199, gap_reason::TORN)
            })
            .collect();
        assert_eq!(report.gaps, expected);
        let sensor_gap = &report.gaps[0];
        assert!(
            sensor_gap.first_missing_tick > 400 && sensor_gap.first_missing_tick < 600,
            "{sensor_gap:?}"
        );
        assert_eq!(
            sensor_gap.missing_ticks,
            1200 - sensor_gap.first_missing_tick
        );

        let rec = Recording::from_bytes(&merged).expect("reads");
        assert!(
            !rec.torn_tail,
            "the merged file is well-formed: {:?}",
            rec.tail_error
        );
        assert_eq!(rec.gaps, report.gaps);
        let torn_rec = Recording::from_bytes(torn).expect("reads");
        assert_eq!(rec.sensor.len(), torn_rec.sensor.len() + 301);
        // Ticks of the gap have no record, and do not count as incomplete.
        let records = rec.tick_records(&rig_config());
        assert!(
            records
                .iter()
                .all(|r| !sensor_gap.covers(r.tick) && r.tick < 1500)
        );
        assert_eq!(
            records.len() + rec.incomplete_ticks(),
            torn_rec.sensor.len() + 300
        );
        assert!(rec.incomplete_ticks() <= 1, "at most the tick cut in half");
        assert_eq!(records.last().map(|r| r.tick), Some(1499));

        // Metadata: each part's, and the totals.
        assert_eq!(rec.metadata[RUN_METADATA]["logger_pid"], "1000");
        assert_eq!(
            rec.metadata[&part_metadata_name(RUN_METADATA, 1)]["logger_pid"],
            "1001"
        );
        let part0 = &rec.metadata[&part_metadata_name(LOGGER_METADATA, 0)];
        assert_eq!(part0["part.torn"], "true");
        assert_eq!(part0["end"], "torn");
        assert_eq!(
            part0[&format!("{}.messages", topics::SENSOR.name)],
            torn_rec.sensor.len().to_string()
        );
        let logger = rec.logger.as_ref().expect("merged logger record");
        assert_eq!(logger.end, "run_complete");
        assert_eq!(
            logger.topics[topics::SENSOR.name],
            TopicCounts {
                messages: rec.sensor.len() as u64,
                lost: sensor_gap.missing_ticks,
                unrecorded: 0,
            }
        );
        assert_eq!(
            logger.total_lost(),
            report.gaps.iter().map(|g| g.missing_ticks).sum::<u64>()
        );
        let merged_meta = Recording::from_bytes(&merged)
            .map(|_| ())
            .and_then(|_| {
                let mut found = None;
                read_records(&merged, |r| {
                    if let Record::Metadata(m) = r
                        && m.name == LOGGER_METADATA
                    {
                        found = Some(m.metadata);
                    }
                    Ok(())
                })?;
                Ok(found)
            })
            .expect("reads")
            .expect("merged record");
        assert_eq!(merged_meta["parts"], "2");
        assert_eq!(merged_meta["torn_parts"], "1");
        assert_eq!(merged_meta["gaps"], TICK_TOPICS.len().to_string());
    }

    #[test]
    fn a_restart_a_hole_inside_a_part_and_a_final_torn_part_each_get_their_gap_records() {
        let dir = TestDir::new("merge-three");
        // Part 0 closed by SIGTERM, with the brake command of tick 17
        // missing and no gap record for it; part 1 from tick 400, killed.
        let part0 = write_part(0, 0..300, 100, Some(17), Some("stopped"));
        let whole = write_part(1, 400..700, 50, None, None);
        let torn = &whole[..whole.len() * 2 / 3];
        let parts = [dir.write_part(0, &part0), dir.write_part(1, torn)];
        let out = dir.0.join("recording.mcap");
        let report = merge_segments(&parts, &out).expect("merges");
        assert_eq!(report.torn_parts, vec![1]);

        let torn_messages = raw_messages(torn);
        let last_tick = TICK_TOPICS
            .iter()
            .map(|t| last_tick_of(&torn_messages, t))
            .max()
            .expect("ticks");
        // Part 0's hole when part 0 is merged, then the restart before part 1.
        let mut expected = vec![RecordingGap::new(
            topics::BRAKE.name,
            17,
            17,
            gap_reason::NOT_RECEIVED,
        )];
        for topic in TICK_TOPICS {
            expected.push(RecordingGap::new(topic, 300, 399, gap_reason::RESTARTED));
        }
        for topic in TICK_TOPICS {
            let last = last_tick_of(&torn_messages, topic);
            if last < last_tick {
                expected.push(RecordingGap::new(
                    topic,
                    last + 1,
                    last_tick,
                    gap_reason::TORN,
                ));
            }
        }
        expected.push(RecordingGap {
            topic: GAP_ALL_TOPICS.to_owned(),
            first_missing_tick: last_tick + 1,
            last_missing_tick: last_tick,
            missing_ticks: 0,
            reason: gap_reason::TORN.to_owned(),
        });
        assert_eq!(report.gaps, expected);

        let rec = Recording::read(&out).expect("reads");
        assert!(!rec.torn_tail);
        assert_eq!(rec.gaps, expected);
        let logger = rec.logger.expect("merged logger record");
        assert_eq!(logger.end, "torn", "the last part was torn");
        assert_eq!(logger.topics[topics::BRAKE.name].lost, 100 + 1);
        assert_eq!(
            rec.metadata[&part_metadata_name(LOGGER_METADATA, 0)]["end"],
            "stopped"
        );
    }

    #[test]
    fn a_missing_or_empty_part_merges_as_torn_and_its_ticks_as_a_gap() {
        let dir = TestDir::new("merge-missing");
        let empty = dir.write_part(0, b"");
        let part1 = dir.write_part(1, &write_part(1, 50..80, 100, None, Some("run_complete")));
        let out = dir.0.join("recording.mcap");
        let report = merge_segments(&[empty, part1.clone()], &out).expect("merges");
        assert_eq!(report.torn_parts, vec![0]);
        assert_eq!(
            report.gaps,
            TICK_TOPICS
                .iter()
                .map(|t| RecordingGap::new(t, 0, 49, gap_reason::TORN))
                .collect::<Vec<_>>()
        );
        let missing = dir.0.join("recording.part07.mcap");
        let report = merge_segments(&[part1.clone(), missing], &out).expect("merges");
        assert_eq!(report.torn_parts, vec![1]);
        assert_eq!(
            report.gaps.last().map(|g| g.topic.as_str()),
            Some(GAP_ALL_TOPICS)
        );
        assert!(matches!(
            merge_segments(std::slice::from_ref(&part1), &part1),
            Err(RecordingError::MergeIntoPart(_))
        ));
        assert!(
            Recording::read(&part1).is_ok(),
            "a refused merge leaves its parts alone"
        );
    }
}
