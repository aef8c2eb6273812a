// Reads a recording with the TypeScript mcap reader (@mcap/core, the one Foxglove uses), twice:
// indexed (summary and message indexes, as Foxglove opens a local file) and streamed (every
// record in file order, CRCs checked). Prints one JSON object: per topic the schema name, the
// count, the first and last log time and every message's JSON parsed; plus what each pass saw.
// Usage: node read_mcap.js FILE
"use strict";
const fs = require("fs");
const { McapIndexedReader, McapStreamReader } = require("@mcap/core");
const fzstd = require("fzstd");

const decompressHandlers = {
  zstd: (buffer, decompressedSize) => fzstd.decompress(buffer, new Uint8Array(Number(decompressedSize))),
};

async function indexed(bytes) {
  const readable = {
    size: async () => BigInt(bytes.length),
    read: async (offset, size) => bytes.subarray(Number(offset), Number(offset + size)),
  };
  const reader = await McapIndexedReader.Initialize({ readable, decompressHandlers });
  const topics = {};
  for (const [id, ch] of reader.channelsById) {
    const schema = reader.schemasById.get(ch.schemaId);
    topics[ch.topic] = { id, schema: schema ? schema.name : null, encoding: schema ? schema.encoding : null,
                         messageEncoding: ch.messageEncoding, count: 0, first: null, last: null, parsed: 0 };
  }
  const byId = new Map([...reader.channelsById].map(([id, ch]) => [id, topics[ch.topic]]));
  const decoder = new TextDecoder();
  for await (const msg of reader.readMessages()) {
    const t = byId.get(msg.channelId);
    const lt = msg.logTime.toString();
    t.count += 1;
    if (t.first === null) t.first = lt;
    t.last = lt;
    JSON.parse(decoder.decode(msg.data));
    t.parsed += 1;
  }
  return { topics, messageCount: Number(reader.statistics.messageCount),
           messageStartTime: reader.statistics.messageStartTime.toString(),
           messageEndTime: reader.statistics.messageEndTime.toString(),
           metadata: reader.metadataIndexes.map((m) => m.name), attachments: reader.attachmentIndexes.map((a) => a.name) };
}

function streamed(bytes) {
  const reader = new McapStreamReader({ decompressHandlers, validateCrcs: true });
  reader.append(bytes);
  const counts = {};
  const channels = new Map();
  let rec;
  while ((rec = reader.nextRecord()) !== undefined) {
    counts[rec.type] = (counts[rec.type] || 0) + 1;
    if (rec.type === "Channel") channels.set(rec.id, rec.topic);
  }
  return { done: reader.done(), records: counts, channels: [...channels.values()].sort() };
}

(async () => {
  const bytes = new Uint8Array(fs.readFileSync(process.argv[2]));
  const out = { indexed: await indexed(bytes), streamed: streamed(bytes) };
  process.stdout.write(JSON.stringify(out));
})().catch((err) => {
  process.stderr.write(String(err && err.stack ? err.stack : err) + "\n");
  process.exit(1);
});
