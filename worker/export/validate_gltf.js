// Runs the Khronos glTF validator (npm gltf-validator) on each glb given on the command line and
// prints one JSON line per file: {file, errors, warnings, infos, messages}. Exit code 1 when any
// file has errors or warnings. Usage: node validate_gltf.js NODE_MODULES_DIR file.glb...
'use strict';
const fs = require('fs');
const path = require('path');
const validator = require(path.join(process.argv[2], 'gltf-validator'));

(async () => {
  let bad = 0;
  for (const file of process.argv.slice(3)) {
    const report = await validator.validateBytes(new Uint8Array(fs.readFileSync(file)), {
      uri: path.basename(file),
      externalResourceFunction: () => Promise.reject(new Error('no external resources')),
    });
    const issues = report.issues;
    const messages = issues.messages.map((m) => `${m.severity} ${m.code} ${m.pointer || ''} ${m.message}`);
    console.log(JSON.stringify({file, errors: issues.numErrors, warnings: issues.numWarnings,
                                infos: issues.numInfos, messages}));
    if (issues.numErrors > 0 || issues.numWarnings > 0) bad++;
  }
  process.exit(bad > 0 ? 1 : 0);
})().catch((e) => { console.error(e); process.exit(2); });
