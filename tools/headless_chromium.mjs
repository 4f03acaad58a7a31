// Debian's Chromium, headless, driven by npm playwright-core, as the browser tests use it
// (../shared/TOOLING.md): a throw-away profile (Playwright refuses --user-data-dir in args),
// no sandbox, no network services of its own, WebGL on SwiftShader.
//   const browser = await openHeadlessChromium(NODE_MODULES_DIR, {width, height});
//   ... browser.page ...; await browser.close();
import fs from 'node:fs';
import os from 'node:os';
import path from 'node:path';
import {createRequire} from 'node:module';

export async function openHeadlessChromium(modules, viewport) {
  const require = createRequire(path.join(path.resolve(modules), 'noop.js'));
  const {chromium} = require('playwright-core');
  const profile = fs.mkdtempSync(path.join(os.tmpdir(), 'citymesh-browser-'));
  try {
    const context = await chromium.launchPersistentContext(profile, {
      executablePath: '/usr/bin/chromium',
      headless: true,
      args: ['--headless', '--no-sandbox', '--disable-gpu', '--disable-quic', '--no-first-run',
             '--disable-background-networking', '--disable-component-update', '--disable-sync',
             '--use-angle=swiftshader', '--enable-unsafe-swiftshader'],
      viewport,
    });
    const page = context.pages()[0] || await context.newPage();
    return {
      page,
      async close() {
        await context.close();
        fs.rmSync(profile, {recursive: true, force: true});
      },
    };
  } catch (e) {
    fs.rmSync(profile, {recursive: true, force: true});
    throw e;
  }
}
