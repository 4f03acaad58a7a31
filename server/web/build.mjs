// Bundles the web console for citymesh-server (server/app/web.h) — offline, from the pinned
// node_modules of this folder (package-lock.json; `npm ci` by deploy/install-deps.sh):
//   OUT/index.html, OUT/style.css     from src/
//   OUT/app.js                        src/app.js + three.js, one ES module (esbuild)
//   OUT/draco/                        the Draco decoder (wasm + wrapper) of the three package
//   OUT/openapi.yaml                  api/openapi.yaml, served at /api
// Usage: node build.mjs --out DIR
import fs from 'node:fs';
import path from 'node:path';
import {fileURLToPath} from 'node:url';

import * as esbuild from 'esbuild';

const here = path.dirname(fileURLToPath(import.meta.url));
const outIndex = process.argv.indexOf('--out');
if (outIndex < 0 || !process.argv[outIndex + 1]) {
  console.error('usage: node build.mjs --out DIR');
  process.exit(2);
}
const out = path.resolve(process.argv[outIndex + 1]);
// Written beside OUT and renamed at the end, so a server never serves a half-written console.
const staging = `${out}.tmp-${process.pid}`;
fs.rmSync(staging, {recursive: true, force: true});
fs.mkdirSync(path.join(staging, 'draco'), {recursive: true});

await esbuild.build({
  entryPoints: [path.join(here, 'src', 'app.js')],
  bundle: true,
  format: 'esm',
  target: ['chrome110', 'firefox115', 'safari16'],
  minify: true,
  sourcemap: false,
  legalComments: 'linked',
  outfile: path.join(staging, 'app.js'),
  logLevel: 'warning',
});
for (const name of ['index.html', 'style.css']) {
  fs.copyFileSync(path.join(here, 'src', name), path.join(staging, name));
}
const draco = path.join(here, 'node_modules', 'three', 'examples', 'jsm', 'libs', 'draco');
for (const name of ['draco_decoder.wasm', 'draco_wasm_wrapper.js', 'draco_decoder.js']) {
  fs.copyFileSync(path.join(draco, name), path.join(staging, 'draco', name));
}
fs.copyFileSync(path.join(here, '..', '..', 'api', 'openapi.yaml'), path.join(staging, 'openapi.yaml'));

fs.rmSync(out, {recursive: true, force: true});
fs.renameSync(staging, out);
const bytes = fs.readdirSync(out, {recursive: true})
  .map((f) => fs.statSync(path.join(out, f))).filter((s) => s.isFile()).reduce((a, s) => a + s.size, 0);
console.log(`citymesh web console: ${out} (${(bytes / 1e6).toFixed(2)} MB)`);
