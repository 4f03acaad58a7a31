// Opens report.html in headless Chromium (Playwright, /usr/bin/chromium), waits until every
// image has loaded, takes a full-page screenshot and prints one JSON line:
// {"images": N, "loaded": M, "width": px, "height": px}. M counts images that decoded
// (complete and naturalWidth > 0). Exit code 1 when not all images loaded, 2 on other errors.
// Usage: node render_report.mjs NODE_MODULES_DIR report.html screenshot.png
import path from 'node:path';
import {pathToFileURL} from 'node:url';

import {openHeadlessChromium} from '../../tools/headless_chromium.mjs';

const [modules, htmlFile, shotFile] = process.argv.slice(2);

let browser;
try {
  browser = await openHeadlessChromium(modules, {width: 1100, height: 900});
  const page = browser.page;
  // The report must be self-contained: any request other than the file itself is a bug.
  const outside = [];
  await page.route('**/*', (route) => {
    const url = route.request().url();
    if (url.startsWith('file:') || url.startsWith('data:')) return route.continue();
    outside.push(url);
    return route.abort();
  });
  await page.goto(pathToFileURL(path.resolve(htmlFile)).href, {waitUntil: 'load'});
  const counts = await page.evaluate(async () => {
    const images = Array.from(document.images);
    await Promise.all(images.map((img) => img.decode().catch(() => null)));
    return {images: images.length,
            loaded: images.filter((img) => img.complete && img.naturalWidth > 0).length};
  });
  await page.screenshot({path: shotFile, fullPage: true});
  const size = await page.evaluate(() => ({width: document.documentElement.scrollWidth,
                                           height: document.documentElement.scrollHeight}));
  console.log(JSON.stringify({...counts, ...size, outside_requests: outside}));
  process.exitCode = counts.loaded === counts.images && outside.length === 0 ? 0 : 1;
} catch (e) {
  console.error(e);
  process.exitCode = 2;
} finally {
  if (browser) await browser.close();
}
