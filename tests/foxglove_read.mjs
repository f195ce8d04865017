// Reads an MCAP file with Foxglove's own TypeScript readers (@mcap/core's indexed reader, every
// CRC checked; @foxglove/rosmsg and @foxglove/rosmsg-serialization decoding each message by the
// ros1msg schema stored in the file) and prints what it found as one JSON object: per topic the
// message count, the metadata records, and per channel the decoded messages with byte arrays
// replaced by their length and, for PNG and JPEG payloads, their declared width and height.
// Used by tests/test_foxglove_reader.py; nothing of salsa's is involved.
import { open } from "node:fs/promises";
import { McapIndexedReader } from "@mcap/core";
import { parse } from "@foxglove/rosmsg";
import { MessageReader } from "@foxglove/rosmsg-serialization";

const path = process.argv[2];
const file = await open(path, "r");
const size = BigInt((await file.stat()).size);
const readable = {
  size: async () => size,
  read: async (offset, length) => {
    const buf = new Uint8Array(Number(length));
    await file.read(buf, 0, buf.length, Number(offset));
    return buf;
  },
};
const reader = await McapIndexedReader.Initialize({ readable });

function imageSize(bytes) {
  if (bytes.length > 24 && bytes[0] === 0x89 && bytes[1] === 0x50) {
    const v = new DataView(bytes.buffer, bytes.byteOffset);
    return { format: "png", width: v.getUint32(16), height: v.getUint32(20) };
  }
  if (bytes.length > 4 && bytes[0] === 0xff && bytes[1] === 0xd8) {
    let i = 2;
    while (i + 9 < bytes.length) {
      if (bytes[i] !== 0xff) return { format: "jpeg" };
      const marker = bytes[i + 1];
      const len = (bytes[i + 2] << 8) | bytes[i + 3];
      if (marker >= 0xc0 && marker <= 0xc3) {
        return { format: "jpeg", height: (bytes[i + 5] << 8) | bytes[i + 6], width: (bytes[i + 7] << 8) | bytes[i + 8] };
      }
      i += 2 + len;
    }
    return { format: "jpeg" };
  }
  return null;
}

function plain(value) {
  if (value instanceof Uint8Array || value instanceof Int8Array) {
    const img = imageSize(value);
    return img ? { bytes: value.length, ...img } : { bytes: value.length };
  }
  if (ArrayBuffer.isView(value)) return Array.from(value, (v) => (typeof v === "bigint" ? v.toString() : v));
  if (Array.isArray(value)) return value.map(plain);
  if (typeof value === "bigint") return value.toString();
  if (value && typeof value === "object") {
    if (typeof value.sec === "number" && typeof value.nsec === "number" && Object.keys(value).length === 2) return value;
    return Object.fromEntries(Object.entries(value).map(([k, v]) => [k, plain(v)]));
  }
  return value;
}

const readers = new Map();
const out = { counts: {}, metadata: {}, messages: {} };
for await (const m of reader.readMessages({ validateCrcs: true })) {
  const channel = reader.channelsById.get(m.channelId);
  if (!readers.has(m.channelId)) {
    const schema = reader.schemasById.get(channel.schemaId);
    if (schema.encoding !== "ros1msg") throw new Error(`${channel.topic}: schema encoding ${schema.encoding}`);
    readers.set(m.channelId, new MessageReader(parse(new TextDecoder().decode(schema.data))));
  }
  const decoded = readers.get(m.channelId).readMessage(m.data);
  out.counts[channel.topic] = (out.counts[channel.topic] ?? 0) + 1;
  (out.messages[channel.topic] ??= []).push({ sequence: m.sequence, log_time: m.logTime.toString(), message: plain(decoded) });
}
for await (const md of reader.readMetadata()) {
  out.metadata[md.name] = Object.fromEntries(md.metadata);
}
await file.close();
process.stdout.write(JSON.stringify(out));
