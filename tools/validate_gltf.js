// Validates glTF files with the Khronos glTF-Validator (npm gltf-validator).
// Usage: node tools/validate_gltf.js FILE... ; exit 1 if any file has errors.
const fs = require('fs');
const path = require('path');
const validator = require(path.resolve('out/validator/node_modules/gltf-validator'));
(async () => {
  let errors = 0;
  for (const f of process.argv.slice(2)) {
    const r = await validator.validateBytes(new Uint8Array(fs.readFileSync(f)));
    const i = r.issues;
    console.log(`${f}: ${i.numErrors} errors, ${i.numWarnings} warnings, ${i.numInfos} infos`);
    for (const m of i.messages) if (m.severity <= 1) console.log(`  ${m.severity === 0 ? 'error' : 'warning'} ${m.code} ${m.pointer || ''}: ${m.message}`);
    errors += i.numErrors;
  }
  process.exit(errors ? 1 : 0);
})();
