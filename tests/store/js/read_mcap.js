// Read an MCAP file with the independent TypeScript reader (@mcap/core) and print what it saw
// as one JSON object: per topic its message count, schema name and encodings, the sequence
// numbers, and the decoded JSON of the first message. Used by tests/store/test_mcap_node.py.
"use strict";
const fs = require("node:fs/promises");
const { McapIndexedReader } = require("@mcap/core");
const { FileHandleReadable } = require("@mcap/nodejs");
const { loadDecompressHandlers } = require("@mcap/support");

async function main() {
  const handle = await fs.open(process.argv[2], "r");
  try {
    const reader = await McapIndexedReader.Initialize({
      readable: new FileHandleReadable(handle),
      decompressHandlers: await loadDecompressHandlers(),
    });
    const topics = {};
    const decoder = new TextDecoder();
    for await (const msg of reader.readMessages()) {
      const channel = reader.channelsById.get(msg.channelId);
      const schema = reader.schemasById.get(channel.schemaId);
      let t = topics[channel.topic];
      if (t === undefined) {
        t = topics[channel.topic] = {
          count: 0,
          schema: schema.name,
          schemaEncoding: schema.encoding,
          messageEncoding: channel.messageEncoding,
          schemaTitle: JSON.parse(decoder.decode(schema.data)).title,
          sequences: [],
          first: JSON.parse(decoder.decode(msg.data)),
        };
      }
      t.count += 1;
      t.sequences.push(msg.sequence);
    }
    process.stdout.write(JSON.stringify({ profile: reader.header.profile, topics }) + "\n");
  } finally {
    await handle.close();
  }
}

main().catch((err) => {
  process.stderr.write(`read_mcap.js: ${err.stack || err}\n`);
  process.exit(1);
});
