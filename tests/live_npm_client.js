// A live-run client on the npm `@foxglove/ws-protocol` FoxgloveClient (and `ws`), for
// tests/live_external_test.py: node live_npm_client.js PORT SUBPROTOCOL GOOD_K BAD_K SECONDS
// It subscribes to every channel, decodes each message (JSON), reads the parameters, sets
// joint1/K to GOOD_K (seen applied when the server publishes it back), then to BAD_K (seen
// refused: a status message with the reason); one JSON line per event on stdout.
"use strict";
const { FoxgloveClient } = require("@foxglove/ws-protocol");
const WebSocket = require("ws");

const [port, subprotocol, goodK, badK, seconds] = process.argv.slice(2);
const say = (o) => process.stdout.write(JSON.stringify(o) + "\n");
const ws = new WebSocket(`ws://127.0.0.1:${port}`, [subprotocol]);
ws.on("unexpected-response", (_req, res) => {
  say({ event: "refused", status: res.statusCode });
  process.exit(3);
});
ws.on("error", (e) => { say({ event: "error", message: String(e) }); process.exit(4); });
const client = new FoxgloveClient({ ws });
const topics = new Map();
const counts = {};
const first = {};
const last = {};
const decoder = new TextDecoder();
let stage = "subscribe";

client.on("open", () => say({ event: "open", protocol: ws.protocol }));
client.on("serverInfo", (i) => say({ event: "serverInfo", name: i.name, capabilities: i.capabilities }));
client.on("advertise", (channels) => {
  for (const c of channels) {
    const sub = client.subscribe(c.id);
    topics.set(sub, c.topic);
    say({ event: "advertise", topic: c.topic, schemaName: c.schemaName, encoding: c.encoding });
  }
});
client.on("message", ({ subscriptionId, timestamp, data }) => {
  const topic = topics.get(subscriptionId);
  const msg = JSON.parse(decoder.decode(data));  // every live channel is JSON
  const t = Number(timestamp) / 1e9;
  counts[topic] = (counts[topic] || 0) + 1;
  if (first[topic] === undefined) first[topic] = t;
  last[topic] = t;
  if (counts[topic] === 1) say({ event: "first", topic, keys: Object.keys(msg) });
});
client.on("status", (s) => {
  say({ event: "status", level: s.level, message: s.message });
  if (stage === "bad" && s.message.includes("refused")) finish();
});
client.on("parameterValues", ({ parameters, id }) => {
  say({ event: "parameterValues", id, parameters });
  const k = parameters.find((p) => p.name === "joint1/K");
  if (stage === "good" && k && k.value === Number(goodK)) {
    stage = "bad";
    client.setParameters([{ name: "joint1/K", value: Number(badK), type: "float64" }], "bad");
  }
});

setTimeout(() => {
  stage = "good";
  client.getParameters([], "get");
  client.subscribeParameterUpdates(["joint1/K"]);
  client.setParameters([{ name: "joint1/K", value: Number(goodK), type: "float64" }], "good");
}, 1500);
setTimeout(() => { say({ event: "timeout", stage }); finish(5); }, Number(seconds) * 1000);

function finish(code = 0) {
  const rates = {};
  for (const topic of Object.keys(counts)) {
    const span = last[topic] - first[topic];
    rates[topic] = { messages: counts[topic], sim_rate_hz: span > 0 ? (counts[topic] - 1) / span : null };
  }
  say({ event: "rates", rates });
  client.close();
  process.exit(code);
}
