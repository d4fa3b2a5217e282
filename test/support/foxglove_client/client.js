// A real Foxglove WebSocket client (@foxglove/ws-protocol's FoxgloveClient on the ws package),
// run by test/test_view.py: connects, subscribes to every advertised channel, records what comes,
// optionally sends malformed messages and sets parameters, and writes it all to a JSON file.
//
// node client.js URL OUT.json [--seconds S] [--malformed] [--set NAME=JSON ...]
//
// It retries the connection for 30 s; once the first /uaman/state message is in (the run goes), it
// gets all parameters, then sends each --set in turn, the next once the last was answered. It ends
// when the server closes the connection, after S seconds (default 120), or 2 s after the last set
// was answered when --until-sets is given.
"use strict";
const fs = require("fs");
const WebSocket = require("ws");
const { FoxgloveClient } = require("@foxglove/ws-protocol");

const argv = process.argv.slice(2);
const url = argv[0];
const outFile = argv[1];
let seconds = 120;
let malformed = false;
let untilSets = false;
const sets = [];
for (let i = 2; i < argv.length; i++) {
  if (argv[i] === "--seconds") seconds = Number(argv[++i]);
  else if (argv[i] === "--malformed") malformed = true;
  else if (argv[i] === "--until-sets") untilSets = true;
  else if (argv[i] === "--set") {
    const [name, ...rest] = argv[++i].split("=");
    sets.push({ name, value: JSON.parse(rest.join("=")) });
  }
}

const out = {
  connected: false, protocol: null, serverInfo: null, channels: [], messages: {}, counts: {},
  statuses: [], parameterValues: [], errors: [], closed: null, malformedSent: 0,
};
const decoder = new TextDecoder();
const started = Date.now();
let finished = false;

function finish(why) {
  if (finished) return;
  finished = true;
  out.closed = why;
  fs.writeFileSync(outFile, JSON.stringify(out));
  process.exit(0);
}
setTimeout(() => finish("timeout"), seconds * 1000);

function connect() {
  // the SDK's server speaks foxglove.sdk.v1; the client offers foxglove.websocket.v1 by default
  const ws = new WebSocket(url, ["foxglove.sdk.v1", FoxgloveClient.SUPPORTED_SUBPROTOCOL]);
  ws.binaryType = "arraybuffer";
  let opened = false;
  ws.on("open", () => { opened = true; out.protocol = ws.protocol; });
  ws.on("error", (err) => {
    if (!opened && Date.now() - started < 30000) {
      setTimeout(connect, 200);
    } else {
      out.errors.push(String(err && err.message));
    }
  });
  ws.on("close", () => { if (opened) finish("server closed"); });
  const client = new FoxgloveClient({ ws });
  const byId = new Map();
  let paramsStarted = false;
  let setIndex = 0;

  function nextSet() {
    if (setIndex < sets.length) {
      const s = sets[setIndex];
      client.setParameters([{ name: s.name, value: s.value }], `set${setIndex}`);
      setIndex++;
    } else if (untilSets) {
      setTimeout(() => finish("sets done"), 2000);
    }
  }

  client.on("open", () => { out.connected = true; });
  client.on("error", (err) => { if (opened) out.errors.push(String(err && err.message)); });
  client.on("serverInfo", (info) => {
    out.serverInfo = info;
    if (malformed) {
      ws.send("{this is not json");
      ws.send(JSON.stringify({ op: "noSuchOperation", x: 1 }));
      ws.send(JSON.stringify({ op: "subscribe", subscriptions: "not a list" }));
      ws.send(new Uint8Array([0xff, 0x00, 0x01]));
      out.malformedSent = 4;
    }
  });
  client.on("status", (st) => out.statuses.push({ level: st.level, message: st.message, id: st.id }));
  client.on("advertise", (channels) => {
    for (const ch of channels) {
      out.channels.push({ id: ch.id, topic: ch.topic, encoding: ch.encoding, schemaName: ch.schemaName,
                          schemaEncoding: ch.schemaEncoding, schema: ch.schema });
      const sub = client.subscribe(ch.id);
      byId.set(sub, ch);
      out.messages[ch.topic] = [];
      out.counts[ch.topic] = 0;
    }
  });
  client.on("parameterValues", (ev) => {
    out.parameterValues.push({ id: ev.id, parameters: ev.parameters });
    if (ev.id === "get-all" || (ev.id && ev.id.startsWith("set"))) nextSet();
  });
  client.on("message", (ev) => {
    const ch = byId.get(ev.subscriptionId);
    if (!ch) return;
    out.counts[ch.topic]++;
    // parameters once the run goes (its first state): the controller is up then
    if (!paramsStarted && ch.topic === "/uaman/state" && out.serverInfo.capabilities.includes("parameters")) {
      paramsStarted = true;
      client.getParameters([], "get-all");
    }
    const logTime = ev.timestamp.toString();
    if (ch.encoding === "json") {
      out.messages[ch.topic].push({ logTime, data: JSON.parse(decoder.decode(ev.data)) });
    } else if (out.messages[ch.topic].length < 5) {
      out.messages[ch.topic].push({ logTime, bytes: ev.data.byteLength });
    }
  });
}
connect();
