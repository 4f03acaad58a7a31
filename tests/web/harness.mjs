// Shared by the browser tests of the web console (tests/web/*.test.mjs): a real citymesh-server
// (and its local worker processes) on 127.0.0.1 port 0 with a data directory of the test, a user
// token from `citymesh-server token create`, and Debian's headless Chromium driven by npm
// playwright-core (tools/headless_chromium.mjs) that may reach only the origins a test allows.
import {spawn, execFileSync} from 'node:child_process';
import fs from 'node:fs';
import path from 'node:path';
import {createRequire} from 'node:module';
import {fileURLToPath} from 'node:url';

export const SOURCE_DIR = process.env.CITYMESH_SOURCE_DIR ||
  path.resolve(path.dirname(fileURLToPath(import.meta.url)), '..', '..');
export const BIN_DIR = process.env.CITYMESH_BIN_DIR || path.join(SOURCE_DIR, 'build', 'bin');
export const WEB_MODULES = path.join(SOURCE_DIR, 'server', 'web', 'node_modules');
export const TOOLS_MODULES = path.join(SOURCE_DIR, 'tools', 'node_modules');

export function need(condition, message) {
  if (!condition) {
    console.error(`FAIL: ${message}`);
    process.exit(1);
  }
}

export function sleep(ms) {
  return new Promise((ok) => setTimeout(ok, ms));
}

export async function startServer(dataDir, {localWorkers = 0, extraArgs = []} = {}) {
  fs.mkdirSync(dataDir, {recursive: true});
  const info = path.join(dataDir, 'server.json');
  fs.rmSync(info, {force: true});
  const logPath = path.join(dataDir, 'server.log');
  const log = fs.openSync(logPath, 'a');
  const proc = spawn(path.join(BIN_DIR, 'citymesh-server'),
                     ['--data', dataDir, '--listen', '127.0.0.1:0', '--local-workers',
                      String(localWorkers), ...extraArgs],
                     {stdio: ['ignore', log, log]});
  let exited = null;
  proc.on('exit', (code) => { exited = code; });
  for (let i = 0; i < 600 && exited === null; ++i) {
    try {
      const {url} = JSON.parse(fs.readFileSync(info, 'utf8'));
      const health = await fetch(`${url}/health`);
      if (health.ok) {
        return {
          url, proc, logPath,
          token(tenant) {
            return execFileSync(path.join(BIN_DIR, 'citymesh-server'),
                                ['token', 'create', '--data', dataDir, '--tenant', tenant],
                                {encoding: 'utf8'}).trim();
          },
          log() { return fs.readFileSync(logPath, 'utf8').slice(-4000); },
          async stop() {
            if (exited !== null) return;
            proc.kill('SIGTERM');
            for (let j = 0; j < 300 && exited === null; ++j) await sleep(50);
            if (exited === null) proc.kill('SIGKILL');
          },
        };
      }
    } catch { /* not up yet */ }
    await sleep(100);
  }
  throw new Error(`citymesh-server did not come up (exit ${exited}); log:\n` +
                  fs.readFileSync(logPath, 'utf8').slice(-4000));
}

export async function openBrowser(viewport = {width: 1280, height: 900}) {
  const {openHeadlessChromium} = await import(path.join(SOURCE_DIR, 'tools', 'headless_chromium.mjs'));
  return openHeadlessChromium(TOOLS_MODULES, viewport);
}

// Drags files or folders from disk onto the element at `selector` and drops them, as a user
// does from a file manager: over the DevTools protocol Chromium gets the paths themselves, so a
// dropped folder arrives as a real FileSystemEntry tree (a DataTransfer made in the page could
// only carry plain files).
export async function dropPaths(page, selector, paths) {
  const box = await page.locator(selector).boundingBox();
  if (!box) throw new Error(`dropPaths: ${selector} is not visible`);
  const x = box.x + box.width / 2;
  const y = box.y + box.height / 2;
  const cdp = await page.context().newCDPSession(page);
  const data = {items: [], files: paths, dragOperationsMask: 1};  // 1: copy
  try {
    for (const type of ['dragEnter', 'dragOver', 'drop']) {
      await cdp.send('Input.dispatchDragEvent', {type, x, y, data});
    }
  } finally {
    await cdp.detach();
  }
}

// Records console errors, page errors, failed requests and requests to origins not in
// `allowed` (which are aborted: the console must work offline).
export async function watchPage(page, allowed) {
  const seen = {console_errors: [], failed_requests: [], outside_requests: []};
  page.on('console', (m) => { if (m.type() === 'error') seen.console_errors.push(m.text()); });
  page.on('pageerror', (e) => seen.console_errors.push(String(e)));
  page.on('requestfailed', (r) => {
    // Aborted on purpose (route change, an outside request) is reported separately.
    const failure = r.failure() ? r.failure().errorText : '';
    if (!/ERR_ABORTED/.test(failure)) seen.failed_requests.push(`${r.url()}: ${failure}`);
  });
  await page.route('**/*', (route) => {
    const origin = new URL(route.request().url()).origin;
    if (allowed.includes(origin) || origin === 'null' || route.request().url().startsWith('blob:') ||
        route.request().url().startsWith('data:')) {
      return route.continue();
    }
    seen.outside_requests.push(route.request().url());
    return route.abort();
  });
  return seen;
}

// axe-core (npm, pinned in server/web) on the current page: the serious and critical violations.
export async function axeViolations(page) {
  // Evaluated over the DevTools protocol: the console's CSP (script-src 'self') would refuse
  // an injected <script>, as it should.
  if (!(await page.evaluate(() => typeof window.axe === 'object'))) {
    await page.evaluate(fs.readFileSync(path.join(WEB_MODULES, 'axe-core', 'axe.min.js'), 'utf8'));
  }
  const result = await page.evaluate(async () => {
    const r = await window.axe.run(document, {resultTypes: ['violations']});
    return r.violations.map((v) => ({id: v.id, impact: v.impact, help: v.help,
                                     nodes: v.nodes.slice(0, 3).map((n) => n.target.join(' '))}));
  });
  return result.filter((v) => v.impact === 'serious' || v.impact === 'critical');
}

// Presses Tab until focus comes round again and returns the controls that never got focus:
// every enabled, visible button, link, input, select and textarea must be reachable by keyboard.
export async function unreachableByKeyboard(page) {
  await page.evaluate(() => {
    document.querySelectorAll('[data-kb]').forEach((n) => n.removeAttribute('data-kb'));
    let i = 0;
    for (const n of document.querySelectorAll('a[href], button, input, select, textarea')) {
      const style = getComputedStyle(n);
      const hidden = n.hidden || n.disabled || style.display === 'none' || style.visibility === 'hidden' ||
        (n.closest('[hidden]') !== null);
      if (!hidden) n.setAttribute('data-kb', String(i++));
    }
    window.__focused = new Set();
    document.addEventListener('focusin', (e) => {
      if (e.target.dataset && e.target.dataset.kb) window.__focused.add(e.target.dataset.kb);
    });
    document.body.focus();
  });
  const total = await page.evaluate(() => document.querySelectorAll('[data-kb]').length);
  for (let i = 0; i < total + 10; ++i) await page.keyboard.press('Tab');
  return page.evaluate(() => [...document.querySelectorAll('[data-kb]')]
    .filter((n) => !window.__focused.has(n.dataset.kb))
    .map((n) => n.outerHTML.slice(0, 120)));
}

// Distinct colours and luma standard deviation of a PNG screenshot, decoded in the page.
export async function pixelStats(page, png) {
  return page.evaluate(async (b64) => {
    const blob = await (await fetch(`data:image/png;base64,${b64}`)).blob();
    const bitmap = await createImageBitmap(blob);
    const c = new OffscreenCanvas(bitmap.width, bitmap.height);
    const g = c.getContext('2d');
    g.drawImage(bitmap, 0, 0);
    const px = g.getImageData(0, 0, c.width, c.height).data;
    const colours = new Set();
    let sum = 0, sum2 = 0;
    for (let i = 0; i < px.length; i += 4) {
      const y = 0.299 * px[i] + 0.587 * px[i + 1] + 0.114 * px[i + 2];
      sum += y; sum2 += y * y;
      colours.add((px[i] << 16) | (px[i + 1] << 8) | px[i + 2]);
    }
    const n = px.length / 4, mean = sum / n;
    return {distinct_colours: colours.size, luma_stddev: Math.sqrt(Math.max(0, sum2 / n - mean * mean)),
            width: c.width, height: c.height};
  }, png.toString('base64'));
}

export function requireFrom(modules) {
  return createRequire(path.join(modules, 'noop.js'));
}
