// Loads a Draco-compressed glb in three.js (GLTFLoader + DRACOLoader, the decoder from
// three/examples/jsm/libs/draco) inside headless Chromium, renders it from above at an oblique
// angle (WebGL on SwiftShader) and prints one JSON line:
//   {"meshes", "triangles", "textured", "console_errors": [...], "outside_requests": [...],
//    "distinct_colours", "luma_stddev", "covered_fraction"}
// — what a portal does with model.glb, offline: every request is answered from disk (three from
// node_modules, the glb from its path) through a virtual origin, and any other request fails.
// Exit code 0 when the model loaded, rendered non-uniform pixels and the console stayed clean;
// 1 otherwise; 2 on errors of this script.
// Usage: node view_glb.mjs NODE_MODULES_DIR model.glb screenshot.png
import fs from 'node:fs';
import path from 'node:path';

import {openHeadlessChromium} from './headless_chromium.mjs';

const [modules, glbFile, shotFile] = process.argv.slice(2).map((p) => path.resolve(p));
const ORIGIN = 'http://citymesh.test';
const types = {'.js': 'text/javascript', '.wasm': 'application/wasm', '.html': 'text/html',
               '.glb': 'model/gltf-binary'};

const page_html = `<!DOCTYPE html><html><head><meta charset="utf-8">
<script type="importmap">{"imports": {"three": "/three/build/three.module.js",
  "three/addons/": "/three/examples/jsm/"}}</script></head>
<body style="margin:0"><canvas id="c" width="800" height="600"></canvas>
<script type="module">
import * as THREE from 'three';
import {GLTFLoader} from 'three/addons/loaders/GLTFLoader.js';
import {DRACOLoader} from 'three/addons/loaders/DRACOLoader.js';
const canvas = document.getElementById('c');
const renderer = new THREE.WebGLRenderer({canvas, preserveDrawingBuffer: true});
const scene = new THREE.Scene();
scene.background = new THREE.Color(0x000000);
scene.add(new THREE.AmbientLight(0xffffff, 2.5));
const draco = new DRACOLoader();
draco.setDecoderPath('/three/examples/jsm/libs/draco/');
const loader = new GLTFLoader();
loader.setDRACOLoader(draco);
loader.load('/model.glb', (gltf) => {
  scene.add(gltf.scene);
  let meshes = 0, triangles = 0, textured = false;
  gltf.scene.traverse((o) => {
    if (!o.isMesh) return;
    meshes++;
    const g = o.geometry;
    triangles += (g.index ? g.index.count : g.attributes.position.count) / 3;
    if (o.material && o.material.map) textured = true;
  });
  const box = new THREE.Box3().setFromObject(gltf.scene);
  const centre = box.getCenter(new THREE.Vector3());
  const size = box.getSize(new THREE.Vector3()).length();
  const camera = new THREE.PerspectiveCamera(50, canvas.width / canvas.height, size / 100,
                                             size * 10);
  // glTF is y-up: look down at the model from a raised, oblique position.
  camera.position.set(centre.x + 0.6 * size, centre.y + 0.7 * size, centre.z + 0.6 * size);
  camera.lookAt(centre);
  renderer.render(scene, camera);
  const gl = renderer.getContext();
  const pixels = new Uint8Array(canvas.width * canvas.height * 4);
  gl.readPixels(0, 0, canvas.width, canvas.height, gl.RGBA, gl.UNSIGNED_BYTE, pixels);
  const colours = new Set();
  let sum = 0, sum2 = 0, covered = 0;
  for (let i = 0; i < pixels.length; i += 4) {
    const y = 0.299 * pixels[i] + 0.587 * pixels[i + 1] + 0.114 * pixels[i + 2];
    sum += y; sum2 += y * y;
    if (pixels[i] || pixels[i + 1] || pixels[i + 2]) covered++;
    colours.add((pixels[i] << 16) | (pixels[i + 1] << 8) | pixels[i + 2]);
  }
  const n = pixels.length / 4, mean = sum / n;
  window.result = {meshes, triangles, textured, distinct_colours: colours.size,
                   luma_stddev: Math.sqrt(Math.max(0, sum2 / n - mean * mean)),
                   covered_fraction: covered / n};
}, undefined, (error) => { window.result = {error: String(error)}; });
</script></body></html>`;

let browser;
try {
  browser = await openHeadlessChromium(modules, {width: 800, height: 600});
  const page = browser.page;
  const consoleErrors = [];
  page.on('console', (m) => { if (m.type() === 'error') consoleErrors.push(m.text()); });
  page.on('pageerror', (e) => consoleErrors.push(String(e)));
  const outside = [];
  await page.route('**/*', async (route) => {
    const url = new URL(route.request().url());
    if (url.origin !== ORIGIN) {
      outside.push(url.href);
      return route.abort();
    }
    let file = null;
    if (url.pathname === '/') file = null;
    else if (url.pathname === '/model.glb') file = glbFile;
    else if (url.pathname.startsWith('/three/')) {
      file = path.join(modules, 'three', path.normalize(url.pathname.slice('/three/'.length)));
    }
    if (url.pathname === '/') {
      return route.fulfill({status: 200, contentType: 'text/html', body: page_html});
    }
    if (!file || !fs.existsSync(file)) return route.fulfill({status: 404, body: 'not found'});
    return route.fulfill({status: 200, contentType: types[path.extname(file)] || 'application/octet-stream',
                          body: fs.readFileSync(file)});
  });
  await page.goto(`${ORIGIN}/`, {waitUntil: 'load'});
  await page.waitForFunction(() => window.result !== undefined, null, {timeout: 120000});
  const result = await page.evaluate(() => window.result);
  await page.screenshot({path: shotFile});
  const out = {...result, console_errors: consoleErrors, outside_requests: outside};
  console.log(JSON.stringify(out));
  const ok = !result.error && result.meshes > 0 && result.distinct_colours > 100 &&
             result.luma_stddev > 5 && consoleErrors.length === 0 && outside.length === 0;
  process.exitCode = ok ? 0 : 1;
} catch (e) {
  console.error(e);
  process.exitCode = 2;
} finally {
  if (browser) await browser.close();
}
