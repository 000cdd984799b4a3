// An independent client of conegrid's live view: Foxglove's own WebSocket protocol
// client connects on loopback, subscribes to the map, decodes its foxglove.Grid with the
// schema the server advertised, and checks the cells against the offline map's .npy.
//
//   node check_live_map.js ws://127.0.0.1:PORT EXPECTED.npy [TIMEOUT_S]
//
// Exits 0 once a published grid equals the .npy bit for bit (and the other channels are
// advertised), 1 with the reason otherwise. Run by tests/it/foxglove.rs.
"use strict";

const fs = require("fs");
const { FoxgloveClient } = require("@foxglove/ws-protocol");
const WebSocket = require("ws");
const protobuf = require("protobufjs");
const descriptor = require("protobufjs/ext/descriptor");

const [url, npyPath, timeoutArg] = process.argv.slice(2);
const EXPECTED_TOPICS = ["/map/grid", "/map", "/pose", "/trajectory", "/scan", "/progress"];

/** A little-endian int32 .npy: its shape and cells. */
function readNpy(path) {
  const bytes = fs.readFileSync(path);
  if (bytes.toString("latin1", 1, 6) !== "NUMPY") throw new Error(`${path}: not a .npy file`);
  const major = bytes[6];
  const headerLength = major === 1 ? bytes.readUInt16LE(8) : bytes.readUInt32LE(8);
  const start = (major === 1 ? 10 : 12);
  const header = bytes.toString("latin1", start, start + headerLength);
  if (!header.includes("'<i4'")) throw new Error(`${path}: not int32: ${header}`);
  const shape = header.match(/'shape': \((\d+), (\d+),? *\)/);
  if (!shape) throw new Error(`${path}: not a 2-D array: ${header}`);
  const [height, width] = [Number(shape[1]), Number(shape[2])];
  const data = bytes.subarray(start + headerLength);
  const cells = new Int32Array(data.buffer.slice(data.byteOffset, data.byteOffset + width * height * 4));
  return { width, height, cells };
}

/** Why `grid` differs from the .npy, or null when it equals it. */
function difference(message, npy) {
  // The decoder built from the descriptor keeps the schema's snake_case field names.
  const grid = {
    columnCount: message.column_count,
    cellStride: message.cell_stride,
    rowStride: message.row_stride,
    fields: message.fields,
    data: message.data,
  };
  if (grid.columnCount !== npy.width) return `${grid.columnCount} columns, expected ${npy.width}`;
  if (grid.cellStride !== 8 || grid.rowStride !== 8 * npy.width) return `strides ${grid.cellStride}/${grid.rowStride}`;
  const rows = grid.data.length / grid.rowStride;
  if (rows !== npy.height) return `${rows} rows, expected ${npy.height}`;
  const field = grid.fields.find((f) => f.name === "log_odds");
  if (!field || field.offset !== 0) return "no log_odds field at offset 0";
  const view = new DataView(grid.data.buffer, grid.data.byteOffset, grid.data.length);
  for (let r = 0; r < rows; r++) {
    // The grid's row 0 is the lowest y; the .npy's (image order) the largest.
    const npyRow = npy.height - 1 - r;
    for (let c = 0; c < npy.width; c++) {
      const got = view.getInt32(r * grid.rowStride + c * 8, true);
      const want = npy.cells[npyRow * npy.width + c];
      if (got !== want) return `cell (row ${npyRow}, column ${c}) is ${got}, expected ${want}`;
    }
  }
  return null;
}

const npy = readNpy(npyPath);
// Foxglove's SDK servers name their version of the protocol `foxglove.sdk.v1` (the same
// messages as ws-protocol's `foxglove.websocket.v1`, with inline schemas), and accept
// only that name; the client is given it, as the Foxglove app offers it.
const SUBPROTOCOLS = ["foxglove.sdk.v1", FoxgloveClient.SUPPORTED_SUBPROTOCOL];
const client = new FoxgloveClient({ ws: new WebSocket(url, SUBPROTOCOLS) });
const topics = new Set();
let gridType = null;
let gridSubscription = null;
let grids = 0;
let lastDifference = "no grid received";

const timer = setTimeout(() => {
  console.error(`no matching grid within the timeout after ${grids} grids: ${lastDifference}; topics seen: ${[...topics].join(", ")}`);
  process.exit(1);
}, 1000 * Number(timeoutArg || 60));

client.on("error", (e) => {
  console.error(`client error: ${e && e.message ? e.message : e}`);
});
client.on("advertise", (channels) => {
  for (const channel of channels) {
    topics.add(channel.topic);
    if (channel.topic === "/map/grid" && gridSubscription === null) {
      if (channel.encoding !== "protobuf" || channel.schemaName !== "foxglove.Grid") {
        console.error(`/map/grid is ${channel.encoding} ${channel.schemaName}`);
        process.exit(1);
      }
      const set = descriptor.FileDescriptorSet.decode(Buffer.from(channel.schema, "base64"));
      gridType = protobuf.Root.fromDescriptor(set).lookupType("foxglove.Grid");
      gridSubscription = client.subscribe(channel.id);
    }
  }
});
client.on("message", ({ subscriptionId, data }) => {
  if (subscriptionId !== gridSubscription) return;
  grids += 1;
  const grid = gridType.decode(new Uint8Array(data.buffer, data.byteOffset, data.byteLength));
  lastDifference = difference(grid, npy);
  const missing = EXPECTED_TOPICS.filter((t) => !topics.has(t));
  if (lastDifference === null && missing.length === 0) {
    clearTimeout(timer);
    console.log(`grid ${grids}: ${npy.width} x ${npy.height} cells equal the offline map; topics ${[...topics].sort().join(" ")}`);
    client.close();
    process.exit(0);
  }
  if (lastDifference === null) lastDifference = `topics missing: ${missing.join(", ")}`;
});
