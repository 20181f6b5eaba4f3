#!/usr/bin/env node
// Opens a rigstack recording the way Lichtblick (and Foxglove) opens it and
// decodes every message, with the packages Lichtblick's own parser uses.
//
//     node check.mjs run.mcap
//     node check.mjs --allow-torn killed.mcap
//
// Lichtblick's `parseChannel` (packages/mcap-support in
// lichtblick-suite/lichtblick) is not published on npm. For message encoding
// `cdr` with schema encoding `ros2msg` it parses the schema text with
// `@lichtblick/rosmsg` (`parse(text, { ros2: true })`) and decodes each
// message with `@lichtblick/rosmsg2-serialization`'s `MessageReader`; this
// script does the same with the same published versions (pinned in
// package.json as mcap-support pins them), and refuses every other encoding
// pair, so that a channel passes here only if it would pass there the same
// way. Chunks are zstd-decompressed with `@lichtblick/wasm-zstd`, as
// Lichtblick does.
//
// A complete file is read with @mcap/core's indexed reader (summary, chunk
// indexes: what a viewer opening a file uses). With --allow-torn the file is
// read linearly with the stream reader, which stops at the torn tail (a
// logger killed mid-run leaves no footer and may end inside a chunk).
//
// Prints a JSON report on stdout: per channel its schema, encodings, whether
// the schema parsed, how many messages decoded and the first decode errors,
// the first and last tick with how many ticks were out of order or skipped,
// the first and last log time,
// per field how many values came through as NaN or infinite, and the first
// and last decoded message (NaN and infinities as strings, 64-bit integers
// as numbers).
//
// Exit status: 0 when every channel parsed and every message decoded, 2 when
// some did not (the report is printed all the same), 1 when the file cannot
// be read (or, without --allow-torn, is not a complete MCAP file).

import { readFile } from "node:fs/promises";

import { parse as parseMessageDefinition } from "@lichtblick/rosmsg";
import { MessageReader } from "@lichtblick/rosmsg2-serialization";
import zstd from "@lichtblick/wasm-zstd";
import { McapIndexedReader, McapStreamReader } from "@mcap/core";

// What Lichtblick accepts with an empty schema text.
const KNOWN_EMPTY_SCHEMA_NAMES = ["std_msgs/Empty", "std_msgs/msg/Empty"];
const FIRST_ERRORS_KEPT = 5;
const EXIT_DECODE_FAILURE = 2;
const EXIT_UNREADABLE = 1;

/** The deserializer of a channel, as parseChannel builds it for cdr + ros2msg; throws where it would. */
function deserializerFor(channel, schema) {
  if (channel.messageEncoding !== "cdr" || schema?.encoding !== "ros2msg") {
    const schemaText = schema == undefined ? "no schema" : `schema encoding '${schema.encoding}'`;
    throw new Error(
      `message encoding '${channel.messageEncoding}' with ${schemaText}: ` +
        "this check reads only cdr with ros2msg (ROS 2 messages, which Lichtblick decodes natively)",
    );
  }
  if (schema.data.length === 0 && !KNOWN_EMPTY_SCHEMA_NAMES.includes(schema.name)) {
    throw new Error(`Schema for ${schema.name} is empty`);
  }
  const definitions = parseMessageDefinition(new TextDecoder().decode(schema.data), { ros2: true });
  const reader = new MessageReader(definitions);
  return (data) => reader.readMessage(data);
}

/** A decoded value as JSON can carry it: NaN and infinities as strings, bigints as numbers. */
function plain(value) {
  if (typeof value === "bigint") {
    return Number(value);
  }
  if (typeof value === "number" && !Number.isFinite(value)) {
    return String(value);
  }
  if (Array.isArray(value) || ArrayBuffer.isView(value)) {
    return Array.from(value, plain);
  }
  if (value !== null && typeof value === "object") {
    return Object.fromEntries(Object.entries(value).map(([k, v]) => [k, plain(v)]));
  }
  return value;
}

/** A log time (ns since the Unix epoch) as an ISO 8601 date, to the millisecond. */
function isoDate(ns) {
  return new Date(Number(ns / 1_000_000n)).toISOString();
}

class ChannelReport {
  constructor(channel, schema) {
    this.topic = channel.topic;
    this.row = {
      schema: schema?.name ?? null,
      schema_encoding: schema?.encoding ?? null,
      message_encoding: channel.messageEncoding,
      type_name: channel.metadata.get("rigstack.type_name") ?? null,
      parse_error: null,
      messages: 0,
      decoded: 0,
      decode_errors: 0,
      first_decode_errors: [],
      first_tick: null,
      last_tick: null,
      // Ticks not after the one before (in the order read), and ticks
      // skipped between two messages.
      ticks_not_increasing: 0,
      ticks_skipped: 0,
      // Log times (ns since the Unix epoch, as decimal strings: they exceed
      // a double's integers) and as dates, as a viewer's timeline shows them.
      first_log_time_ns: null,
      last_log_time_ns: null,
      first_log_time: null,
      last_log_time: null,
      nan: {},
      infinite: {},
      first: null,
      last: null,
    };
    try {
      this.deserialize = deserializerFor(channel, schema);
    } catch (e) {
      this.row.parse_error = String(e?.message ?? e);
    }
  }

  add(message) {
    const row = this.row;
    row.messages += 1;
    const logTime = message.logTime;
    if (row.first_log_time_ns == undefined || logTime < BigInt(row.first_log_time_ns)) {
      row.first_log_time_ns = String(logTime);
      row.first_log_time = isoDate(logTime);
    }
    if (row.last_log_time_ns == undefined || logTime > BigInt(row.last_log_time_ns)) {
      row.last_log_time_ns = String(logTime);
      row.last_log_time = isoDate(logTime);
    }
    if (this.deserialize == undefined) {
      return;
    }
    let value;
    try {
      value = this.deserialize(message.data);
    } catch (e) {
      row.decode_errors += 1;
      if (row.first_decode_errors.length < FIRST_ERRORS_KEPT) {
        row.first_decode_errors.push(`message ${message.sequence}: ${e?.message ?? e}`);
      }
      return;
    }
    row.decoded += 1;
    for (const [field, v] of Object.entries(value)) {
      if (typeof v === "number" && Number.isNaN(v)) {
        row.nan[field] = (row.nan[field] ?? 0) + 1;
      } else if (typeof v === "number" && !Number.isFinite(v)) {
        row.infinite[field] = (row.infinite[field] ?? 0) + 1;
      }
    }
    if (typeof value.tick === "bigint" || typeof value.tick === "number") {
      const tick = Number(value.tick);
      if (row.last_tick == undefined) {
        row.first_tick = tick;
      } else if (tick <= row.last_tick) {
        row.ticks_not_increasing += 1;
      } else {
        row.ticks_skipped += tick - row.last_tick - 1;
      }
      row.last_tick = row.last_tick == undefined ? tick : Math.max(row.last_tick, tick);
    }
    const shown = plain(value);
    row.first ??= shown;
    row.last = shown;
  }

  get failed() {
    return this.row.parse_error != undefined || this.row.decode_errors > 0;
  }
}

class Report {
  constructor(file, reader) {
    this.file = file;
    this.reader = reader;
    this.torn = false;
    this.tailError = null;
    this.channels = new Map();
  }

  channel(channel, schema) {
    if (!this.channels.has(channel.id)) {
      this.channels.set(channel.id, new ChannelReport(channel, schema));
    }
  }

  message(message) {
    const channel = this.channels.get(message.channelId);
    if (channel == undefined) {
      throw new Error(`message on channel ${message.channelId}, which no channel record declared`);
    }
    channel.add(message);
  }

  toJSON() {
    const channels = [...this.channels.values()];
    const failures = channels
      .filter((c) => c.failed)
      .map((c) => `${c.topic}: ${c.row.parse_error ?? `${c.row.decode_errors} messages did not decode`}`);
    return {
      file: this.file,
      reader: this.reader,
      torn: this.torn,
      tail_error: this.tailError,
      total_messages: channels.reduce((n, c) => n + c.row.messages, 0),
      decoded_messages: channels.reduce((n, c) => n + c.row.decoded, 0),
      channels: Object.fromEntries(channels.map((c) => [c.topic, c.row])),
      failures,
    };
  }
}

async function decompressHandlers() {
  await zstd.isLoaded;
  return {
    zstd: (buffer, decompressedSize) => new Uint8Array(zstd.decompress(buffer, Number(decompressedSize))),
  };
}

async function readIndexed(file, bytes) {
  const report = new Report(file, "indexed");
  const reader = await McapIndexedReader.Initialize({
    readable: {
      size: async () => BigInt(bytes.byteLength),
      read: async (offset, length) => bytes.subarray(Number(offset), Number(offset + length)),
    },
    decompressHandlers: await decompressHandlers(),
  });
  for (const channel of reader.channelsById.values()) {
    report.channel(channel, reader.schemasById.get(channel.schemaId));
  }
  for await (const message of reader.readMessages({ validateCrcs: true })) {
    report.message(message);
  }
  return report;
}

async function readStream(file, bytes) {
  const report = new Report(file, "stream");
  const reader = new McapStreamReader({ decompressHandlers: await decompressHandlers(), validateCrcs: true });
  const schemas = new Map();
  reader.append(bytes);
  try {
    for (let record; (record = reader.nextRecord()); ) {
      if (record.type === "Schema") {
        schemas.set(record.id, record);
      } else if (record.type === "Channel") {
        report.channel(record, schemas.get(record.schemaId));
      } else if (record.type === "Message") {
        report.message(record);
      }
    }
  } catch (e) {
    // The torn tail: whatever the reader throws there (a cut chunk, a bad CRC).
    report.torn = true;
    report.tailError = String(e?.message ?? e);
    return report;
  }
  if (!reader.done()) {
    report.torn = true;
    report.tailError = `no footer: ${reader.bytesRemaining()} bytes of an unfinished record at the end`;
  }
  return report;
}

async function main(args) {
  const allowTorn = args.includes("--allow-torn");
  const files = args.filter((a) => a !== "--allow-torn");
  if (files.length !== 1 || files[0].startsWith("-")) {
    console.error("usage: node check.mjs [--allow-torn] RECORDING.mcap");
    return EXIT_UNREADABLE;
  }
  const [file] = files;
  let report;
  try {
    const bytes = await readFile(file);
    report = allowTorn ? await readStream(file, bytes) : await readIndexed(file, bytes);
  } catch (e) {
    const hint = allowTorn ? "" : " (a torn file needs --allow-torn)";
    console.error(`lichtblick-check: cannot read ${file}: ${e?.message ?? e}${hint}`);
    return EXIT_UNREADABLE;
  }
  const json = report.toJSON();
  console.log(JSON.stringify(json, null, 2));
  for (const failure of json.failures) {
    console.error(`lichtblick-check: ${failure}`);
  }
  return json.failures.length > 0 ? EXIT_DECODE_FAILURE : 0;
}

process.exitCode = await main(process.argv.slice(2));
