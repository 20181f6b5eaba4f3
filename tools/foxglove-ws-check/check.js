// The tests' Foxglove WebSocket client (tests/viewer.rs): connects to a
// rig-viewer with @foxglove/ws-protocol's client (the `foxglove.websocket.v1`
// protocol, which the server negotiates as `foxglove.sdk.v1`), subscribes to the
// topics asked for, decodes each message with a CDR reader built from the
// channel's advertised ros2msg schema, and prints one JSON report on stdout.
//
//   node check.js --url ws://127.0.0.1:PORT --topics rigstack/sensor,rigstack/viewer/status \
//     [--min-messages 20] [--timeout-s 60]
//
// It retries the connection until the timeout (the server may not be up
// yet) and ends when every topic has its messages, when the server closes
// after it connected (the run is over), or at the timeout. Exit 0 with the
// report in every case it can report; the test judges it.

"use strict";

const { FoxgloveClient } = require("@foxglove/ws-protocol");
const { parse } = require("@lichtblick/rosmsg");
const { MessageReader } = require("@lichtblick/rosmsg2-serialization");
const WebSocket = require("ws");

const SDK_SUBPROTOCOL = "foxglove.sdk.v1";

function args() {
  const out = { url: null, topics: [], minMessages: 20, timeoutS: 60 };
  const argv = process.argv.slice(2);
  for (let i = 0; i < argv.length; i += 2) {
    const [key, value] = [argv[i], argv[i + 1]];
    if (value === undefined) throw new Error(`${key} needs a value`);
    if (key === "--url") out.url = value;
    else if (key === "--topics") out.topics = value.split(",").filter((t) => t);
    else if (key === "--min-messages") out.minMessages = Number(value);
    else if (key === "--timeout-s") out.timeoutS = Number(value);
    else throw new Error(`unknown argument ${key}`);
  }
  if (!out.url || out.topics.length === 0) throw new Error("--url and --topics are required");
  return out;
}

// JSON has no BigInt, NaN or typed arrays: numbers, strings, plain arrays.
function plain(value) {
  if (typeof value === "bigint") return Number(value);
  if (typeof value === "number" && !Number.isFinite(value)) return String(value);
  if (ArrayBuffer.isView(value)) return Array.from(value, plain);
  if (Array.isArray(value)) return value.map(plain);
  if (value && typeof value === "object") {
    return Object.fromEntries(Object.entries(value).map(([k, v]) => [k, plain(v)]));
  }
  return value;
}

function main() {
  const opts = args();
  const started = Date.now();
  const report = {
    connected: false,
    subprotocol: null,
    attempts: 0,
    server_name: null,
    advertised: [],
    topics: {},
    errors: [],
    end: null,
  };
  for (const topic of opts.topics) {
    report.topics[topic] = {
      subscribed: false,
      schema_name: null,
      schema_encoding: null,
      message_encoding: null,
      messages: 0,
      decode_errors: 0,
      first_tick: null,
      last_tick: null,
      ticks_increasing: true,
      first_timestamp_ns: null,
      first: null,
    };
  }
  let finished = false;
  let client = null;
  const readers = new Map(); // subscription id -> { topic, reader }

  const finish = (end) => {
    if (finished) return;
    finished = true;
    report.end = end;
    report.elapsed_s = (Date.now() - started) / 1000;
    process.stdout.write(JSON.stringify(report) + "\n");
    try {
      if (client) client.close();
    } catch (_) {
      // Closing a socket that is gone already.
    }
    process.exit(0);
  };
  setTimeout(() => finish("timeout"), opts.timeoutS * 1000);

  const done = () =>
    opts.topics.every((t) => report.topics[t].messages >= opts.minMessages);

  const connect = () => {
    if (finished) return;
    report.attempts += 1;
    // The foxglove crate's server (0.30) negotiates only `foxglove.sdk.v1`:
    // the `foxglove.websocket.v1` protocol (FoxgloveClient's) under its new
    // name. Offer both, as current Foxglove and Lichtblick do.
    const ws = new WebSocket(opts.url, [SDK_SUBPROTOCOL, FoxgloveClient.SUPPORTED_SUBPROTOCOL]);
    let opened = false;
    ws.on("error", () => {
      // Not up yet (refused): try again shortly. After the open the close
      // handler decides.
    });
    ws.on("close", () => {
      if (opened) finish("closed");
      else setTimeout(connect, 100);
    });
    ws.on("open", () => {
      opened = true;
      report.connected = true;
      report.subprotocol = ws.protocol;
    });
    client = new FoxgloveClient({ ws });
    client.on("serverInfo", (info) => {
      report.server_name = info.name;
    });
    client.on("advertise", (channels) => {
      for (const channel of channels) {
        report.advertised.push(channel.topic);
        const entry = report.topics[channel.topic];
        if (!entry || entry.subscribed) continue;
        entry.schema_name = channel.schemaName;
        entry.schema_encoding = channel.schemaEncoding ?? null;
        entry.message_encoding = channel.encoding;
        try {
          const definitions = parse(channel.schema, { ros2: true });
          const reader = new MessageReader(definitions);
          const id = client.subscribe(channel.id);
          readers.set(id, { topic: channel.topic, reader });
          entry.subscribed = true;
        } catch (e) {
          report.errors.push(`${channel.topic}: schema: ${e.message}`);
        }
      }
    });
    client.on("message", ({ subscriptionId, timestamp, data }) => {
      const sub = readers.get(subscriptionId);
      if (!sub) return;
      const entry = report.topics[sub.topic];
      let message;
      try {
        message = sub.reader.readMessage(data);
      } catch (e) {
        entry.decode_errors += 1;
        if (entry.decode_errors <= 3) report.errors.push(`${sub.topic}: decode: ${e.message}`);
        return;
      }
      entry.messages += 1;
      const tick = message.tick === undefined ? null : Number(message.tick);
      if (entry.first === null) {
        entry.first = plain(message);
        entry.first_tick = tick;
        entry.first_timestamp_ns = Number(timestamp);
      }
      if (tick !== null && entry.last_tick !== null && tick <= entry.last_tick) {
        entry.ticks_increasing = false;
      }
      entry.last_tick = tick;
      if (done()) finish("enough");
    });
  };
  connect();
}

try {
  main();
} catch (e) {
  process.stderr.write(`foxglove-ws-check: ${e.message}\n`);
  process.exit(1);
}
