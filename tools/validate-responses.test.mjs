#!/usr/bin/env node
// Self-test of validate-responses.mjs: the good recording passes (exit 0), every line of the bad
// recording fails on its own (exit 1, one FAIL line), usage errors exit 2. Also checks that every
// endpoint named in api/README.md is in api/openapi.yaml, so the prose contract and the spec
// cannot drift. Run from the repository root: node tools/validate-responses.test.mjs

import fs from 'node:fs';
import os from 'node:os';
import path from 'node:path';
import { spawnSync } from 'node:child_process';
import { createRequire } from 'node:module';
import { fileURLToPath } from 'node:url';

const require = createRequire(import.meta.url);
const yaml = require('js-yaml');
const here = path.dirname(fileURLToPath(import.meta.url));
const root = path.resolve(here, '..');
const script = path.join(here, 'validate-responses.mjs');
const spec = path.join(root, 'api', 'openapi.yaml');

let failed = 0;
function check(condition, what) {
  console.log(`${condition ? 'ok  ' : 'FAIL'} ${what}`);
  if (!condition) failed++;
}

function run(recorded) {
  const r = spawnSync(process.execPath, [script, spec, recorded], { encoding: 'utf8' });
  return { code: r.status, out: `${r.stdout}${r.stderr}` };
}

const good = run(path.join(here, 'testdata', 'responses_good.jsonl'));
check(good.code === 0, `good recording passes (exit ${good.code})\n${good.out}`);

const tmp = fs.mkdtempSync(path.join(os.tmpdir(), 'validate-responses-'));
const badLines = fs
  .readFileSync(path.join(here, 'testdata', 'responses_bad.jsonl'), 'utf8')
  .split('\n')
  .filter((l) => l.trim());
badLines.forEach((line, i) => {
  const file = path.join(tmp, `bad${i}.jsonl`);
  fs.writeFileSync(file, `${line}\n`);
  const r = run(file);
  const fails = r.out.split('\n').filter((l) => l.startsWith('FAIL')).length;
  check(r.code === 1 && fails === 1, `bad case '${JSON.parse(line).why}' fails (exit ${r.code})`);
});
const all = run(path.join(here, 'testdata', 'responses_bad.jsonl'));
check(all.code === 1 && all.out.includes(`${badLines.length} failed`), 'bad recording fails as a whole');

const usage = spawnSync(process.execPath, [script], { encoding: 'utf8' });
check(usage.status === 2, `missing arguments exit 2 (exit ${usage.status})`);
const missing = run(path.join(tmp, 'does-not-exist.jsonl'));
check(missing.code === 2, `unreadable recording exits 2 (exit ${missing.code})`);
fs.rmSync(tmp, { recursive: true, force: true });

// Every "METHOD /path" of the README tables is a documented operation.
const doc = yaml.load(fs.readFileSync(spec, 'utf8'));
const normalize = (p) => p.replace(/\{[^}]+\}/g, '{}').replace(/\?.*$/, '');
const documented = new Set();
for (const [p, item] of Object.entries(doc.paths)) {
  for (const m of Object.keys(item)) documented.add(`${m.toUpperCase()} ${normalize(p)}`);
}
const readme = fs.readFileSync(path.join(root, 'api', 'README.md'), 'utf8');
const endpoints = new Set();
for (const row of readme.split('\n').filter((l) => l.startsWith('| `'))) {
  const cell = row.split('|')[1];
  for (const m of cell.matchAll(/`(GET|PUT|POST|DELETE|HEAD|PATCH) ([^`\s]+)`/g)) {
    endpoints.add(`${m[1]} ${normalize(m[2])}`);
  }
  // "`GET /a`, `GET /b`" rows list several; "`GET /a`, `DELETE /a`" too: all caught above.
}
check(endpoints.size >= 25, `README lists ${endpoints.size} endpoints`);
// A spec parameter segment ("{}") also covers a README literal ("/processes/reconstruct").
const covers = (specEntry, readmeEntry) => {
  const [sm, sp] = specEntry.split(' ');
  const [rm, rp] = readmeEntry.split(' ');
  const a = sp.split('/');
  const b = rp.split('/');
  return sm === rm && a.length === b.length && a.every((seg, i) => seg === b[i] || seg === '{}');
};
for (const e of endpoints) {
  check([...documented].some((d) => covers(d, e)), `README endpoint ${e} is in openapi.yaml`);
}

console.log(failed ? `${failed} check(s) failed` : 'all checks passed');
process.exit(failed ? 1 : 0);
