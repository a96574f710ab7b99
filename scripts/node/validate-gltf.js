// Validate glTF files with the Khronos glTF validator and print one JSON
// line per file: {"file", "errors", "warnings", "infos", "messages"}.
// Usage: node scripts/node/validate-gltf.js FILE.glb [...]
// NODE_PATH must include the directory holding gltf-validator (.tools/node_modules).
const fs = require("fs");
const validator = require("gltf-validator");

async function main(files) {
  let failed = false;
  for (const file of files) {
    const report = await validator.validateBytes(new Uint8Array(fs.readFileSync(file)), { maxIssues: 100 });
    const issues = report.issues;
    const messages = issues.messages.filter((m) => m.severity === 0).slice(0, 10).map((m) => `${m.code} ${m.pointer || ""}: ${m.message}`);
    console.log(JSON.stringify({ file, errors: issues.numErrors, warnings: issues.numWarnings, infos: issues.numInfos, messages }));
    failed = failed || issues.numErrors > 0;
  }
  process.exit(failed ? 1 : 0);
}

main(process.argv.slice(2)).catch((e) => { console.error(e); process.exit(2); });
