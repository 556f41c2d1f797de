// Read an MCAP file with the independent TypeScript reader (@mcap/core) and print what it saw
// as one JSON object: per topic its message count, schema name and encodings, the sequence
// numbers, and the first message decoded (JSON, or protobuf with the FileDescriptorSet the file
// holds as its schema, by @mcap/support and protobufjs; int64 as decimal strings, NaN as null).
// Every protobuf message is decoded. Used by tests/store/test_mcap_node.py.
"use strict";
const fs = require("node:fs/promises");
const { McapIndexedReader } = require("@mcap/core");
const { FileHandleReadable } = require("@mcap/nodejs");
const { loadDecompressHandlers, protobufFromBinaryDescriptor } = require("@mcap/support");

async function main() {
  const handle = await fs.open(process.argv[2], "r");
  try {
    const reader = await McapIndexedReader.Initialize({
      readable: new FileHandleReadable(handle),
      decompressHandlers: await loadDecompressHandlers(),
    });
    const topics = {};
    const decoder = new TextDecoder();
    const protoTypes = new Map();
    const protoType = (schema) => {
      if (!protoTypes.has(schema.id)) {
        protoTypes.set(schema.id, protobufFromBinaryDescriptor(schema.data).lookupType(schema.name));
      }
      return protoTypes.get(schema.id);
    };
    for await (const msg of reader.readMessages()) {
      const channel = reader.channelsById.get(msg.channelId);
      const schema = reader.schemasById.get(channel.schemaId);
      let decoded;
      let title;
      if (schema.encoding === "protobuf" && channel.messageEncoding === "protobuf") {
        const type = protoType(schema);
        decoded = type.toObject(type.decode(msg.data), { longs: String, arrays: true, defaults: true });
        title = type.fullName.replace(/^\./, "");
      }
      let t = topics[channel.topic];
      if (t === undefined) {
        if (decoded === undefined) {
          decoded = JSON.parse(decoder.decode(msg.data));
          title = JSON.parse(decoder.decode(schema.data)).title;
        }
        t = topics[channel.topic] = {
          count: 0,
          schema: schema.name,
          schemaEncoding: schema.encoding,
          messageEncoding: channel.messageEncoding,
          schemaTitle: title,
          sequences: [],
          first: decoded,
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
