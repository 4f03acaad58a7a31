// web/cesium_cors (issue 9, "Must show"): what a city SDI portal does — a bare CesiumJS page
// (npm cesium, pinned in server/web; its own local copy, no Ion, no imagery, no network) served
// from a second loopback origin loads the stable result URL /jobs/{id}/results/tileset.json of
// citymesh-server cross-origin (CORS preflight for the Authorization header, then tileset.json
// and its glb tiles), waits for the first tiles to load, and must see non-uniform pixels, no
// console errors, no failed or outside requests.
// Reuses the job that web/console made (CITYMESH_WEB_TEST_DIR/console: fixture web_job).
import fs from 'node:fs';
import http from 'node:http';
import path from 'node:path';

import {WEB_MODULES, need, openBrowser, pixelStats, startServer, watchPage} from './harness.mjs';

const WORK = path.join(process.env.CITYMESH_WEB_TEST_DIR, 'console');
const jobFile = path.join(WORK, 'job.json');
need(fs.existsSync(jobFile), `${jobFile} missing: web/console (fixture web_job) did not finish`);
const {job, token} = JSON.parse(fs.readFileSync(jobFile, 'utf8'));
const CESIUM = path.join(WEB_MODULES, 'cesium', 'Build', 'Cesium');
need(fs.existsSync(path.join(CESIUM, 'Cesium.js')), `${CESIUM}/Cesium.js missing: npm ci in server/web`);

// The portal: any page on another origin, here a bare one with Cesium's files beside it.
const PAGE = `<!doctype html><html lang="en"><head><meta charset="utf-8"><title>portal</title>
<script>window.CESIUM_BASE_URL = '/cesium/';</script>
<script src="/cesium/Cesium.js"></script>
<link rel="stylesheet" href="/cesium/Widgets/widgets.css">
<style>html, body, #globe { margin: 0; width: 100%; height: 100%; }</style></head>
<body><div id="globe"></div><script>
(async () => {
  const {url, token} = window.portal;
  Cesium.Ion.defaultAccessToken = '';
  const viewer = new Cesium.Viewer('globe', {
    baseLayer: false, baseLayerPicker: false, geocoder: false, timeline: false, animation: false,
    homeButton: false, sceneModePicker: false, navigationHelpButton: false, fullscreenButton: false,
    infoBox: false, selectionIndicator: false, skyBox: false, skyAtmosphere: false,
    contextOptions: {webgl: {preserveDrawingBuffer: true}}});
  // Only the tileset draws: a black background without the globe, so non-uniform pixels are tiles.
  viewer.scene.globe.show = false;
  viewer.scene.backgroundColor = Cesium.Color.BLACK;
  const resource = new Cesium.Resource({url, headers: {Authorization: 'Bearer ' + token}});
  const tileset = await Cesium.Cesium3DTileset.fromUrl(resource);
  viewer.scene.primitives.add(tileset);
  let tiles = 0;
  tileset.tileLoad.addEventListener(() => { tiles++; });
  tileset.initialTilesLoaded.addEventListener(() => {
    viewer.scene.requestRender();
    setTimeout(() => { window.result = {tiles_loaded: tiles}; }, 500);
  });
  tileset.tileFailed.addEventListener((e) => { window.result = {error: 'tile failed: ' + e.url + ' ' + e.message}; });
  await viewer.zoomTo(tileset, new Cesium.HeadingPitchRange(0.5, -0.6, tileset.boundingSphere.radius * 2.5));
})().catch((e) => { window.result = {error: String(e && e.stack || e)}; });
</script></body></html>`;

const types = {'.js': 'text/javascript', '.css': 'text/css', '.json': 'application/json',
               '.wasm': 'application/wasm', '.png': 'image/png', '.jpg': 'image/jpeg',
               '.svg': 'image/svg+xml', '.html': 'text/html', '.xml': 'application/xml'};
const portal = http.createServer((req, res) => {
  const pathname = decodeURIComponent(new URL(req.url, 'http://x').pathname);
  if (pathname === '/') {
    res.writeHead(200, {'Content-Type': 'text/html'});
    return res.end(PAGE);
  }
  const file = path.join(CESIUM, path.normalize(pathname.replace(/^\/cesium\//, '')));
  if (!pathname.startsWith('/cesium/') || !file.startsWith(CESIUM) || !fs.existsSync(file) ||
      !fs.statSync(file).isFile()) {
    res.writeHead(404);
    return res.end();
  }
  res.writeHead(200, {'Content-Type': types[path.extname(file)] || 'application/octet-stream'});
  fs.createReadStream(file).pipe(res);
});
await new Promise((ok) => portal.listen(0, '127.0.0.1', ok));
const portalOrigin = `http://127.0.0.1:${portal.address().port}`;

const server = await startServer(path.join(WORK, 'data'));
let failed = false;
const check = (ok, message) => {
  if (!ok) failed = true;
  console[ok ? 'log' : 'error'](`${ok ? 'ok' : 'FAIL'}: ${message}`);
};
const browser = await openBrowser({width: 960, height: 640});
try {
  const page = browser.page;
  need(new URL(server.url).origin !== portalOrigin, 'two origins');
  const seen = await watchPage(page, [portalOrigin, server.url]);
  const fromServer = [];
  page.on('response', (r) => {
    if (r.url().startsWith(server.url)) {
      fromServer.push({url: r.url().slice(server.url.length), status: r.status(),
                       method: r.request().method(), cors: r.headers()['access-control-allow-origin']});
    }
  });
  const tilesetUrl = `${server.url}/jobs/${job}/results/tileset.json`;
  await page.addInitScript((p) => { window.portal = p; }, {url: tilesetUrl, token});
  const t0 = Date.now();
  await page.goto(`${portalOrigin}/`);
  await page.waitForFunction(() => window.result !== undefined, null, {timeout: 150000, polling: 500});
  const result = await page.evaluate(() => window.result);
  await page.waitForTimeout(500);
  const shot = await page.screenshot();
  if (process.env.CITYMESH_SCREENSHOTS) {
    fs.writeFileSync(path.join(process.env.CITYMESH_SCREENSHOTS, 'cesium-portal.png'), shot);
  }
  const pixels = await pixelStats(page, shot);
  check(!result.error, `the tileset loaded in CesiumJS: ${JSON.stringify(result)}`);
  check(result.tiles_loaded >= 1, `tiles loaded: ${result.tiles_loaded}`);
  const tileRequests = fromServer.filter((r) => r.url.endsWith('.glb'));
  check(tileRequests.length >= 1 && tileRequests.every((r) => r.status === 200 && r.cors === '*'),
        `glb tiles came cross-origin with CORS: ${JSON.stringify(tileRequests.slice(0, 4))}`);
  const tilesetResponse = fromServer.find((r) => r.url.endsWith('/tileset.json') && r.method === 'GET');
  check(tilesetResponse && tilesetResponse.status === 200 && tilesetResponse.cors === '*',
        `tileset.json came cross-origin with CORS: ${JSON.stringify(tilesetResponse)}`);
  check(pixels.distinct_colours > 50 && pixels.luma_stddev > 3, `non-uniform canvas: ${JSON.stringify(pixels)}`);
  check(seen.console_errors.length === 0, `no console errors: ${JSON.stringify(seen.console_errors)}`);
  check(seen.failed_requests.length === 0, `no failed requests (CORS errors fail them): ${JSON.stringify(seen.failed_requests)}`);
  check(seen.outside_requests.length === 0, `no request outside the two origins (no Ion, no imagery): ${JSON.stringify(seen.outside_requests)}`);
  console.log(JSON.stringify({cesium_cors: {seconds: (Date.now() - t0) / 1000, tiles: result.tiles_loaded,
                                            requests_to_server: fromServer.length, pixels}}));
} catch (e) {
  failed = true;
  console.error(e);
} finally {
  await browser.close();
  await server.stop();
  portal.close();
}
console.log(failed ? '0 passed, 1 failed' : '1 passed, 0 failed');
process.exit(failed ? 1 : 0);
