// Prints the JSON schemas that @foxglove/schemas publishes, by name, with the package's version.
// Usage: node dump_schemas.js NAME...   (e.g. FrameTransforms SceneUpdate)
"use strict";
const schemas = require("@foxglove/schemas/jsonschema");
const version = require("@foxglove/schemas/package.json").version;
const out = { version, schemas: {} };
for (const name of process.argv.slice(2)) {
  if (!(name in schemas)) {
    process.stderr.write(`@foxglove/schemas ${version} has no schema ${name}\n`);
    process.exit(1);
  }
  out.schemas[name] = schemas[name];
}
process.stdout.write(JSON.stringify(out));
