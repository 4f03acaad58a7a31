// web/console (issue 9, "Must show"): a real citymesh-server with two local worker processes;
// Debian's headless Chromium (npm playwright-core) signs in to the console with a token and
// uploads the simulator's tiny block four ways: the folder dragged onto the drop zone, the folder
// picker (resumable chunked uploads, per-file progress), a .tar.gz through the archive picker and
// a .zip dropped. It starts a job on the last one, follows it to success over Server-Sent Events,
// opens the three.js viewer (textured model.glb, camera centres by platform, the cmd.glb heat
// map toggle), restarts the job from `export` (earlier stages reused) to success again, starts
// and cancels a second job, and checks on every page: no console errors, no request leaves the
// server's origin (offline), axe-core finds no serious/critical violation, every control is
// reachable with Tab. The job runs on the aerial images only, with a smaller feature and dense
// budget, so that the whole pipeline (validate … evaluate) fits the CI budget.
//
// Leaves the server's data directory (with the job) in CITYMESH_WEB_TEST_DIR/console for
// web/cesium_cors, which loads that job's tileset from another origin.
// Env: CITYMESH_BIN_DIR, CITYMESH_SOURCE_DIR, CITYMESH_E2E_DIR (tiny7 block), CITYMESH_WEB_TEST_DIR;
// CITYMESH_SCREENSHOTS=DIR also writes the README screenshots there (docs/console-*.png);
// CITYMESH_WEB_TEST_OPTIONS=JSON replaces the job options (e.g. '{"stages":["validate"]}' to work
// on the upload and progress pages without waiting for a whole pipeline; the viewer checks then fail).
import {execFileSync} from 'node:child_process';
import fs from 'node:fs';
import path from 'node:path';

import {axeViolations, dropPaths, need, openBrowser, pixelStats, startServer,
        unreachableByKeyboard, watchPage} from './harness.mjs';

const BLOCK = path.join(process.env.CITYMESH_E2E_DIR, 'tiny7');
const WORK = path.join(process.env.CITYMESH_WEB_TEST_DIR, 'console');
const SHOTS = process.env.CITYMESH_SCREENSHOTS || '';
// Cheaper than the defaults, same stages: the console, not the pipeline, is under test here.
const JOB_OPTIONS = process.env.CITYMESH_WEB_TEST_OPTIONS
  ? JSON.parse(process.env.CITYMESH_WEB_TEST_OPTIONS)
  : {features: {max_image_size_px: 1600, max_features: 4000},
     dense: {max_image_size_px: 640, tasks: 2}, mesh: {max_depth: 9}};

need(fs.existsSync(path.join(BLOCK, 'block.json')), `${BLOCK}/block.json missing (fixture e2e/simulate_tiny)`);
fs.rmSync(WORK, {recursive: true, force: true});
const started = Date.now();
const server = await startServer(path.join(WORK, 'data'), {localWorkers: 2});
const token = server.token('survey-office');
const browser = await openBrowser();
const page = browser.page;
const report = {};
let failed = false;
const check = (ok, message) => {
  if (!ok) {
    failed = true;
    console.error(`FAIL: ${message}`);
  } else {
    console.log(`ok: ${message.split('\n')[0].slice(0, 160)}`);
  }
};
const pageChecks = async (name) => {
  const violations = await axeViolations(page);
  check(violations.length === 0, `${name}: axe-core serious/critical violations: ${JSON.stringify(violations)}`);
  const unreachable = await unreachableByKeyboard(page);
  check(unreachable.length === 0, `${name}: every control reachable with Tab; not: ${JSON.stringify(unreachable)}`);
};

try {
  const seen = await watchPage(page, [server.url]);
  const events = [];
  page.on('response', (r) => {
    if (r.url().includes('/events')) events.push({status: r.status(), type: r.headers()['content-type']});
  });

  // Sign in (the browser asks for HTML: / answers the console, not the landing JSON).
  await page.goto(`${server.url}/`);
  await page.waitForSelector('#token');
  check(page.url().endsWith('#/signin'), `an anonymous visit lands on the sign-in page (${page.url()})`);
  await pageChecks('sign-in');
  await page.getByLabel('API token').fill(token);
  await page.getByLabel('API token').press('Enter');
  await page.waitForSelector('h1:has-text("Jobs")');
  const stored = await page.evaluate(() => ({session: {...sessionStorage}, local: {...localStorage}}));
  check(JSON.stringify(stored) === JSON.stringify({session: {'citymesh.token': token}, local: {}}),
        `only the user's own token is stored, in sessionStorage: ${JSON.stringify(Object.keys(stored.session))}`);

  // Upload the block folder by dragging it onto the drop zone, as from a file manager.
  await page.click('nav >> text=Datasets');
  await page.waitForSelector('#drop-zone');
  await pageChecks('datasets');
  const manifest = JSON.parse(fs.readFileSync(path.join(BLOCK, 'block.json'), 'utf8'));
  const readyCount = () => page.$$eval('td', (tds) => tds.filter((td) => td.textContent === 'ready').length);
  const uploaded = async (what, count) => {
    await page.waitForSelector('text=is uploaded and committed', {timeout: 180000});
    await page.waitForFunction((n) => [...document.querySelectorAll('td')]
      .filter((td) => td.textContent === 'ready').length === n, count, {timeout: 60000});
    check(true, `${what} uploads and commits as dataset ${count}`);
  };
  const fileRows = () => page.$$eval('.file', (nodes) => nodes.map((n) => ({
    path: n.dataset.path, state: n.querySelector('span')?.textContent,
    value: n.querySelector('progress').value, max: n.querySelector('progress').max})));
  const uploadStart = Date.now();
  await dropPaths(page, '#drop-zone', [BLOCK]);
  await uploaded('the block folder dropped on the drop zone', 1);
  report.upload_seconds = (Date.now() - uploadStart) / 1000;
  const rows = await fileRows();
  const expected = manifest.images.length;
  check(rows.filter((r) => r.path.startsWith('images/')).length === expected,
        `one progress bar per image (${rows.length} rows, ${expected} images)`);
  check(rows.every((r) => r.state === 'done' && r.value === r.max), 'every file reached 100 %');
  await pageChecks('datasets after upload');
  if (SHOTS) {
    await page.evaluate(() => window.scrollTo(0, 0));
    await page.screenshot({path: path.join(SHOTS, 'console-upload.png'), fullPage: false});
  }

  // The same folder through the folder picker (keyboard users, browsers without drag and drop).
  await page.setInputFiles('#folder', BLOCK);
  await uploaded('the block folder chosen in the folder picker', 2);
  check((await fileRows()).every((r) => r.state === 'done'), 'every file of the picked folder is done');

  // The block as one archive: the console reads block.json out of it in the browser, creates the
  // dataset, sends the archive whole (POST .../archive) and commits. A .tar.gz through the
  // archive picker, a .zip dropped on the drop zone.
  const tarball = path.join(WORK, 'tiny7.tar.gz');
  execFileSync('tar', ['-czf', tarball, '-C', path.dirname(BLOCK), path.basename(BLOCK)]);
  await page.setInputFiles('#archive', tarball);
  await uploaded('a .tar.gz of the block chosen in the archive picker', 3);
  const zipball = path.join(WORK, 'tiny7.zip');
  execFileSync('python3', ['-m', 'zipfile', '-c', zipball, path.basename(BLOCK)], {cwd: path.dirname(BLOCK)});
  await dropPaths(page, '#drop-zone', [zipball]);
  await uploaded('a .zip of the block dropped on the drop zone', 4);
  const archiveRow = await fileRows();
  check(archiveRow.length === 1 && archiveRow[0].path === 'tiny7.zip' && archiveRow[0].value === archiveRow[0].max,
        `the archive upload shows one bar at 100 %: ${JSON.stringify(archiveRow)}`);
  check(await readyCount() === 4, 'the list shows the four committed datasets');

  // Start the job: aerial only (the checkboxes), cheaper options (the JSON field).
  await page.getByLabel('mms', {exact: true}).uncheck();
  await page.getByLabel('backpack', {exact: true}).uncheck();
  await page.getByLabel(/Job options/).fill(JSON.stringify(JOB_OPTIONS));
  await page.click('text=Start the job');
  await page.waitForSelector('#job-status');
  const jobId = decodeURIComponent(page.url().split('#/jobs/')[1]);
  await page.waitForSelector('tr[data-stage="validate"]');
  await pageChecks('job (running)');
  const jobStart = Date.now();
  await page.waitForFunction(() => /successful|failed|dismissed/.test(
    document.querySelector('#job-status strong')?.textContent || ''), null, {timeout: 540000, polling: 1000});
  report.job_seconds = (Date.now() - jobStart) / 1000;
  const status = await page.textContent('#job-status strong');
  check(status === 'successful', `the job succeeded (${status})`);
  if (status !== 'successful') {
    throw new Error(`job ${jobId} ${status}: ${await page.textContent('#job-status')}\n${await page.textContent('#log')}`);
  }
  check(events.length > 0 && events[0].status === 200 && /text\/event-stream/.test(events[0].type),
        `progress came over Server-Sent Events: ${JSON.stringify(events)}`);
  const stages = await page.$$eval('tr[data-stage]', (trs) => trs.map((tr) => ({
    name: tr.dataset.stage, status: tr.children[1].textContent, progress: tr.querySelector('progress').value})));
  check(stages.length >= 10 && stages.every((s) => s.status === 'successful' && s.progress === 100),
        `every stage bar at 100 %: ${JSON.stringify(stages)}`);
  const log = await page.textContent('#log');
  check(log.split('\n').length >= 5, `the log tail shows the job's log (${log.split('\n').length} lines)`);

  // The viewer.
  await page.waitForSelector('#viewer[data-ready="true"]', {timeout: 120000});
  await page.waitForTimeout(500);
  const info = await page.textContent('#viewer-info');
  check(/textured/.test(info), `the viewer shows the textured model: ${info}`);
  const legend = await page.textContent('.legend');
  check(/aerial \(\d+\)/.test(legend), `camera centres coloured by platform: ${legend}`);
  const shot = await page.locator('#viewer').screenshot();
  const pixels = await pixelStats(page, shot);
  report.viewer = pixels;
  check(pixels.distinct_colours > 100 && pixels.luma_stddev > 5, `the viewer canvas is not uniform: ${JSON.stringify(pixels)}`);
  if (SHOTS) await page.screenshot({path: path.join(SHOTS, 'console-job.png'), fullPage: true});
  // The heat map toggle, by keyboard.
  await page.focus('#toggle-heatmap');
  await page.keyboard.press('Space');
  await page.waitForFunction(() => document.querySelector('#toggle-heatmap').checked);
  await page.waitForTimeout(1500);
  const heat = await page.locator('#viewer').screenshot();
  check(!heat.equals(shot), 'toggling the heat map changes the view (cmd.glb drawn)');
  if (SHOTS) await page.locator('#viewer').screenshot({path: path.join(SHOTS, 'console-heatmap.png')});
  const reportHtml = await page.evaluate(async () => {
    const a = document.querySelector('#report-link');
    return a ? (await (await fetch(a.href)).text()).slice(0, 2000) : '';
  });
  check(/<html/i.test(reportHtml), 'the job page links the HTML report');
  await pageChecks('job (finished)');

  // Restart from a stage: the console's select and button. The server answers with the job
  // accepted again, the stages before `export` kept (their artifacts are reused), `export` and
  // what follows queued; the job runs to success once more and the viewer comes back.
  await page.selectOption('#restart-from', 'export');
  const [restartAnswer] = await Promise.all([
    page.waitForResponse((r) => r.url().includes(`/jobs/${jobId}/restart`)),
    page.click('#restart'),
  ]);
  const restarted = await restartAnswer.json();
  const order = restarted.stages.map((st) => st.name);
  const kept = restarted.stages.slice(0, order.indexOf('export'));
  const rerun = restarted.stages.slice(order.indexOf('export'));
  check(restartAnswer.status() === 200 && ['accepted', 'running'].includes(restarted.status) &&
        kept.length >= 8 && kept.every((st) => st.status === 'successful') &&
        rerun.length >= 1 && rerun.every((st) => st.status !== 'successful'),
        `restart from export keeps ${kept.map((st) => st.name)} and re-runs ${rerun.map((st) => `${st.name}:${st.status}`)}`);
  await page.waitForFunction(() => document.querySelector('#job-status strong')?.textContent === 'successful' &&
    document.querySelector('#viewer[data-ready="true"]'), null, {timeout: 300000, polling: 500});
  check(true, 'the restarted job succeeds again and the viewer shows its model');

  // Cancel: a new job with the default options on the first dataset (from the list), cancelled
  // from its page while a stage runs; the job ends dismissed and its Cancel button is disabled.
  await page.click('nav >> text=Datasets');
  await page.click('button:has-text("New job on") >> nth=0');
  await page.click('text=Start the job');
  await page.waitForSelector('#job-status strong');
  const cancelledId = decodeURIComponent(page.url().split('#/jobs/')[1]);
  check(cancelledId !== jobId, `a second job started (${cancelledId})`);
  await page.waitForFunction(() => [...document.querySelectorAll('tr[data-stage] td:nth-child(2)')]
    .some((td) => td.textContent === 'running'), null, {timeout: 120000, polling: 200});
  await page.click('#cancel');
  await page.waitForFunction(() => document.querySelector('#job-status strong')?.textContent === 'dismissed',
                             null, {timeout: 60000, polling: 200});
  check(await page.isDisabled('#cancel'), 'the cancelled job is dismissed and its Cancel button disabled');
  const afterCancel = await (await fetch(`${server.url}/jobs/${cancelledId}`,
                                         {headers: {Authorization: `Bearer ${token}`}})).json();
  check(afterCancel.status === 'dismissed' && !afterCancel.stages.some((st) => st.status === 'running'),
        `the server holds the job dismissed, no stage running: ${afterCancel.stages.map((st) => `${st.name}:${st.status}`)}`);
  await pageChecks('job (dismissed)');

  await page.click('nav >> text=Jobs');
  await page.waitForSelector(`a[href="#/jobs/${jobId}"]`);
  await pageChecks('jobs');
  // The comparison page offers the successful job (a comparison needs two: not made here).
  await page.click('nav >> text=Comparisons');
  await page.waitForSelector('#compare fieldset');
  check(await page.isVisible(`#cmp-${jobId}`), 'the comparison page lists the successful job');
  await pageChecks('comparisons');
  // A JSON client gets the OGC landing page at the same URL.
  const landing = await page.evaluate(async () => (await fetch('/', {headers: {Accept: 'application/json'}})).json());
  check(landing.links.some((l) => l.rel === 'http://www.opengis.net/def/rel/ogc/1.0/conformance'),
        'a JSON client gets the OGC API landing page at /');

  check(seen.console_errors.length === 0, `no console errors: ${JSON.stringify(seen.console_errors)}`);
  check(seen.outside_requests.length === 0, `nothing fetched from outside the server (offline): ${JSON.stringify(seen.outside_requests)}`);
  check(seen.failed_requests.length === 0, `no failed requests: ${JSON.stringify(seen.failed_requests)}`);
  fs.writeFileSync(path.join(WORK, 'job.json'), JSON.stringify({job: jobId, token}));
  report.total_seconds = (Date.now() - started) / 1000;
  console.log(JSON.stringify({web_console: report}));
} catch (e) {
  failed = true;
  console.error(e);
  console.error(server.log());
} finally {
  await browser.close();
  await server.stop();
}
console.log(failed ? '0 passed, 1 failed' : '1 passed, 0 failed');
process.exit(failed ? 1 : 0);
