// Foxglove's own WebSocket client (@foxglove/ws-protocol's FoxgloveClient, on the `ws` package) as a viewer:
//   node count.mjs ws://127.0.0.1:PORT
// Connects (retrying for up to CONNECT_TIMEOUT_MS while the server is not up yet), subscribes to every
// channel as it is advertised, counts messages per topic, and when the server closes the connection prints
// {"advertised": [topic, ...], "counts": {topic: n}} on one line and exits 0. Any error: a message on
// stderr and exit 1. Used by tests/integration/test_foxglove_outside_client.py.
import foxglove from "@foxglove/ws-protocol";
import { WebSocket } from "ws";

const { FoxgloveClient } = foxglove; // a CommonJS package: its exports come as the default import
const CONNECT_TIMEOUT_MS = 60_000;
const RETRY_MS = 100;

const url = process.argv[2];
if (!url) {
  fail("usage: node count.mjs ws://HOST:PORT");
}
const deadline = Date.now() + CONNECT_TIMEOUT_MS;

function fail(message) {
  console.error(`count.mjs: ${message}`);
  process.exit(1);
}

function connect() {
  const ws = new WebSocket(url, [FoxgloveClient.SUPPORTED_SUBPROTOCOL]);
  const client = new FoxgloveClient({ ws });
  const advertised = []; // topics, in the order their channels were advertised
  const topicOf = new Map(); // subscription id → topic
  const counts = {};
  let opened = false;

  client.on("open", () => {
    opened = true;
    if (ws.protocol !== FoxgloveClient.SUPPORTED_SUBPROTOCOL) {
      fail(`server chose subprotocol ${JSON.stringify(ws.protocol)}`);
    }
  });
  client.on("advertise", (channels) => {
    for (const channel of channels) {
      advertised.push(channel.topic);
      topicOf.set(client.subscribe(channel.id), channel.topic);
    }
  });
  client.on("message", ({ subscriptionId }) => {
    const topic = topicOf.get(subscriptionId);
    if (topic === undefined) {
      fail(`message for unknown subscription ${subscriptionId}`);
    }
    counts[topic] = (counts[topic] ?? 0) + 1;
  });
  client.on("error", (error) => {
    if (opened) {
      fail(`error while connected: ${error?.message ?? error}`);
    } // before the connection opened: the server is not up yet, and "close" follows
  });
  client.on("close", (event) => {
    if (opened) {
      process.stdout.write(`${JSON.stringify({ advertised, counts })}\n`, () => process.exit(0));
      return;
    }
    if (Date.now() > deadline) {
      fail(`no server at ${url} within ${CONNECT_TIMEOUT_MS / 1000} s (last close code ${event?.code})`);
    }
    setTimeout(connect, RETRY_MS);
  });
}

connect();
