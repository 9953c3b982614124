// Read an MCAP file with the TypeScript MCAP libraries that Foxglove uses to open files, and
// print what a viewer would see as JSON: the header, the schemas and channels, the metadata,
// and per topic the message count, the first message (its text; every message is parsed as
// JSON) and whether log times increase. Usage: node read_mcap.mjs FILE.mcap
import { McapIndexedReader } from "@mcap/core";
import { FileHandleReadable } from "@mcap/nodejs";
import { loadDecompressHandlers } from "@mcap/support";
import { open } from "node:fs/promises";

const path = process.argv[2];
const handle = await open(path, "r");
try {
  const reader = await McapIndexedReader.Initialize({
    readable: new FileHandleReadable(handle),
    decompressHandlers: await loadDecompressHandlers(),
  });
  const decoder = new TextDecoder();
  const schemas = {};
  for (const [id, s] of reader.schemasById) {
    // as text: JSON numbers beyond 2^53 (the int64 bounds) do not survive JSON.parse
    schemas[id] = { name: s.name, encoding: s.encoding, text: decoder.decode(s.data) };
    JSON.parse(schemas[id].text);
  }
  const channels = {};
  for (const [id, c] of reader.channelsById) {
    channels[id] = { topic: c.topic, messageEncoding: c.messageEncoding, schemaId: c.schemaId };
  }
  const topics = {};
  for await (const m of reader.readMessages()) {
    const topic = reader.channelsById.get(m.channelId).topic;
    const t = (topics[topic] ??= { count: 0, first: null, ordered: true, last: -1n, publishTimes: 0 });
    const text = decoder.decode(m.data);
    JSON.parse(text); // every message is JSON
    if (t.count === 0) t.first = text; // as text, for the same reason as the schemas
    if (m.logTime < t.last) t.ordered = false;
    if (m.publishTime > 0n) t.publishTimes += 1;
    t.last = m.logTime;
    t.count += 1;
  }
  for (const t of Object.values(topics)) delete t.last;
  const metadata = [];
  for await (const md of reader.readMetadata()) {
    metadata.push({ name: md.name, keys: [...md.metadata.keys()] });
  }
  console.log(
    JSON.stringify({
      profile: reader.header.profile,
      library: reader.header.library,
      messageCount: Number(reader.statistics?.messageCount ?? -1),
      chunkCompression: [...new Set(reader.chunkIndexes.map((c) => c.compression))],
      schemas,
      channels,
      topics,
      metadata,
    }),
  );
} finally {
  await handle.close();
}
