// The citymesh web console: hash-routed pages on the REST API of the same origin.
//   #/signin              token sign-in
//   #/datasets            datasets, folder upload (drag and drop or folder picker), start a job
//   #/jobs                jobs
//   #/jobs/{id}           live progress (SSE), stage bars, log tail, cancel, restart, 3D view
//   #/comparisons[/{id}]  platform comparisons of successful jobs (POST /v1/comparisons)
import {ApiError, clearToken, json, readEvents, request, setToken, token} from './api.js';
import {filesFromDrop, filesFromInput, isArchive, uploadArchive, uploadBlock} from './upload.js';
import {JobViewer, PLATFORM_COLOURS} from './viewer.js';

const main = document.getElementById('main');
let leavePage = () => {};  // stops the current page's streams when the route changes

function el(tag, attrs = {}, ...children) {
  const node = document.createElement(tag);
  for (const [key, value] of Object.entries(attrs)) {
    if (key.startsWith('on')) node.addEventListener(key.slice(2), value);
    else if (value === true) node.setAttribute(key, '');
    else if (value !== false && value !== undefined && value !== null) node.setAttribute(key, value);
  }
  for (const child of children.flat()) {
    if (child !== null && child !== undefined) node.append(child instanceof Node ? child : String(child));
  }
  return node;
}

function announce(text) {
  document.getElementById('announce').textContent = text;
}

function errorBox(e) {
  return el('p', {class: 'error', role: 'alert'}, e instanceof Error ? e.message : String(e));
}

function when(iso) {
  return iso ? new Date(iso).toLocaleString() : '';
}

function page(title, ...content) {
  document.title = `${title} · citymesh console`;
  main.replaceChildren(el('h1', {}, title), ...content);
  main.focus();
}

// ---- sign in ----------------------------------------------------------------------------------
function signInPage() {
  const input = el('input', {id: 'token', type: 'password', autocomplete: 'current-password',
                              required: true, 'aria-describedby': 'token-help'});
  const remember = el('input', {id: 'remember', type: 'checkbox'});
  const status = el('div');
  const form = el('form', {onsubmit: async (event) => {
    event.preventDefault();
    setToken(input.value.trim(), remember.checked);
    try {
      await json('GET', '/jobs?limit=1');
      location.hash = '#/jobs';
    } catch (e) {
      clearToken();
      status.replaceChildren(errorBox(e.status === 401 ? 'That token is not valid.' : e));
    }
  }},
  el('p', {}, el('label', {for: 'token'}, 'API token'), input),
  el('p', {id: 'token-help', class: 'muted'},
     'A user token from `citymesh-server token create`. It is kept in this tab only, or on this ',
     'device if you tick the box; nothing else is stored.'),
  el('p', {}, remember, el('label', {for: 'remember'}, 'Remember on this device')),
  el('p', {}, el('button', {type: 'submit', class: 'primary'}, 'Sign in')),
  status);
  page('Sign in', form);
  input.focus();
}

// ---- datasets ---------------------------------------------------------------------------------
async function datasetsPage() {
  const list = el('div', {}, el('p', {}, 'Loading…'));
  const uploadArea = el('section', {'aria-labelledby': 'upload-title'});
  page('Datasets', uploadArea, el('h2', {}, 'Your datasets'), list);
  const refresh = async () => {
    try {
      const answer = await json('GET', '/v1/datasets?limit=100');
      const items = answer.items || [];
      list.replaceChildren(items.length ? el('table', {},
        el('thead', {}, el('tr', {}, ['Name', 'Id', 'Status', 'Files', 'Created', ''].map((h) => el('th', {scope: 'col'}, h)))),
        el('tbody', {}, items.map((d) => el('tr', {},
          el('td', {}, d.name), el('td', {}, el('code', {}, d.id)), el('td', {}, d.status),
          el('td', {}, `${d.files_complete ?? ''} / ${d.files_total ?? ''}`), el('td', {}, when(d.created)),
          el('td', {}, d.status === 'ready'
            ? el('button', {type: 'button', onclick: () => renderSubmit(uploadArea, d)}, `New job on ${d.name}`)
            : ''))))) : el('p', {class: 'muted'}, 'No datasets yet.'));
    } catch (e) {
      list.replaceChildren(errorBox(e));
    }
  };
  renderUpload(uploadArea, refresh);
  await refresh();
}

function renderUpload(area, onUploaded) {
  const picker = el('input', {id: 'folder', type: 'file', webkitdirectory: true, multiple: true,
                               class: 'visually-hidden'});
  const archive = el('input', {id: 'archive', type: 'file', accept: '.tar,.tar.gz,.tgz,.zip',
                                class: 'visually-hidden'});
  const drop = el('div', {class: 'drop', id: 'drop-zone'},
    el('p', {}, 'Drop a survey block folder (with its block.json) or a .tar, .tar.gz or .zip of it here, or'),
    el('label', {for: 'folder', class: 'button-like'}, 'Choose a block folder'), picker, ' ',
    el('label', {for: 'archive', class: 'button-like'}, 'Choose an archive'), archive);
  const progress = el('div', {class: 'files', tabindex: 0, role: 'region', 'aria-label': 'upload progress per file'});
  const status = el('div', {role: 'status'});
  area.replaceChildren(el('h2', {id: 'upload-title'}, 'Upload a survey block'), drop, status, progress);
  const start = async (items) => {
    const rows = new Map();
    status.replaceChildren(el('p', {}, `Uploading ${items.length} files…`));
    progress.replaceChildren();
    try {
      const single = items.length === 1 && isArchive(items[0].file) ? items[0].file : null;
      const dataset = single ? await uploadArchive(single, {
        onDataset: (d) => status.replaceChildren(el('p', {}, `Dataset ${d.id} created; uploading ${single.name}…`)),
        onProgress: (sent, total) => {
          let row = rows.get(single.name);
          if (!row) {
            row = el('progress', {max: 1, value: 0, 'aria-label': `upload of ${single.name}`});
            rows.set(single.name, row);
            progress.append(el('div', {class: 'file', 'data-path': single.name}, row, ' ', el('code', {}, single.name)));
          }
          row.max = Math.max(total, 1);
          row.value = sent;
        },
      }) : await uploadBlock(items, {
        onDataset: (d) => status.replaceChildren(el('p', {}, `Dataset ${d.id} created; uploading…`)),
        onFile: (path, sent, total, state) => {
          let row = rows.get(path);
          if (!row) {
            const bar = el('progress', {max: 1, value: 0, 'aria-label': `upload of ${path}`});
            row = {bar, state: el('span', {class: 'muted'})};
            rows.set(path, row);
            progress.append(el('div', {class: 'file', 'data-path': path}, bar, ' ', el('code', {}, path), ' ', row.state));
          }
          row.bar.max = Math.max(total, 1);
          row.bar.value = state === 'done' ? row.bar.max : sent;
          row.state.textContent = state;
        },
      });
      status.replaceChildren(el('p', {class: 'status-successful'}, `Dataset ${dataset.id} is uploaded and committed.`));
      announce('Upload complete');
      renderSubmit(area, dataset, status.firstChild);
      onUploaded();
    } catch (e) {
      status.replaceChildren(errorBox(e));
    }
  };
  picker.addEventListener('change', () => start(filesFromInput(picker.files)));
  archive.addEventListener('change', () => start([{path: archive.files[0].name, file: archive.files[0]}]));
  drop.addEventListener('dragover', (e) => { e.preventDefault(); drop.classList.add('over'); });
  drop.addEventListener('dragleave', () => drop.classList.remove('over'));
  drop.addEventListener('drop', async (e) => {
    e.preventDefault();
    drop.classList.remove('over');
    start(await filesFromDrop(e.dataTransfer));
  });
}

function renderSubmit(area, dataset, note) {
  const platforms = ['aerial', 'mms', 'backpack'].map((p) =>
    el('span', {}, el('input', {type: 'checkbox', id: `platform-${p}`, value: p, checked: true}),
       el('label', {for: `platform-${p}`}, p)));
  const options = el('textarea', {id: 'options', rows: 3, cols: 60, spellcheck: 'false'}, '{}');
  const status = el('div');
  const form = el('form', {id: 'submit-job', onsubmit: async (event) => {
    event.preventDefault();
    try {
      const parsed = JSON.parse(options.value || '{}');
      const chosen = [...form.querySelectorAll('input[type=checkbox]:checked')].map((c) => c.value);
      if (chosen.length && chosen.length < 3) parsed.platforms = chosen;
      const job = await json('POST', '/processes/reconstruct/execution', {dataset: dataset.id, options: parsed});
      location.hash = `#/jobs/${job.jobID}`;
    } catch (e) {
      status.replaceChildren(errorBox(e instanceof SyntaxError ? `options: ${e.message}` : e));
    }
  }},
  el('h2', {}, `New job on ${dataset.name || dataset.id}`),
  el('fieldset', {}, el('legend', {}, 'Platforms'), platforms),
  el('p', {}, el('label', {for: 'options'}, 'Job options (JSON, README “Job options”)'), el('br'), options),
  el('p', {}, el('button', {type: 'submit', class: 'primary'}, 'Start the job')), status);
  area.querySelector('#submit-job')?.remove();
  area.append(form);
  (note || form.querySelector('button')).scrollIntoView?.();
}

// ---- jobs -------------------------------------------------------------------------------------
async function jobsPage() {
  const list = el('div', {}, el('p', {}, 'Loading…'));
  page('Jobs', list);
  try {
    const answer = await json('GET', '/jobs?limit=100');
    const jobs = answer.jobs || [];
    list.replaceChildren(jobs.length ? el('table', {},
      el('thead', {}, el('tr', {}, ['Job', 'Dataset', 'Status', 'Progress', 'Created'].map((h) => el('th', {scope: 'col'}, h)))),
      el('tbody', {}, jobs.map((j) => el('tr', {},
        el('td', {}, el('a', {href: `#/jobs/${j.jobID}`}, j.jobID)), el('td', {}, j.dataset || ''),
        el('td', {class: `status-${j.status}`}, j.status),
        el('td', {}, el('progress', {max: 100, value: j.progress, 'aria-label': `progress of ${j.jobID}`}), ` ${Math.round(j.progress)} %`),
        el('td', {}, when(j.created))))))
      : el('p', {class: 'muted'}, 'No jobs yet. Upload a dataset and start one.'));
  } catch (e) {
    list.replaceChildren(errorBox(e));
  }
}

const TERMINAL = new Set(['successful', 'failed', 'dismissed']);

async function jobPage(id) {
  const abort = new AbortController();
  leavePage = () => abort.abort();
  const head = el('p', {id: 'job-status', role: 'status'});
  const overall = el('progress', {id: 'job-progress', max: 100, value: 0, 'aria-label': 'job progress'});
  const stages = el('tbody');
  const log = el('pre', {class: 'log', id: 'log', tabindex: 0, 'aria-label': 'job log (last lines)'});
  const stageSelect = el('select', {id: 'restart-from'});
  const actions = el('p', {},
    el('button', {type: 'button', id: 'cancel', onclick: async () => {
      try { await json('DELETE', `/jobs/${id}`); } catch (e) { head.after(errorBox(e)); }
    }}, 'Cancel the job'), ' ',
    el('label', {for: 'restart-from'}, 'Restart from stage'), stageSelect, ' ',
    el('button', {type: 'button', id: 'restart', onclick: async () => {
      try {
        await json('POST', `/jobs/${id}/restart?from=${encodeURIComponent(stageSelect.value)}`);
        leavePage();
        jobPage(id);
      } catch (e) { head.after(errorBox(e)); }
    }}, 'Restart'));
  const results = el('section', {'aria-labelledby': 'results-title'});
  page(`Job ${id}`, head, el('p', {}, overall), actions,
       el('h2', {}, 'Stages'),
       el('table', {class: 'stages'}, el('thead', {}, el('tr', {}, ['Stage', 'Status', 'Progress', 'Tasks', 'Message'].map((h) => el('th', {scope: 'col'}, h)))), stages),
       el('h2', {}, 'Log'), log, results);
  const logLines = [];
  let lastStatus = null;
  const show = (status) => {
    lastStatus = status;
    head.replaceChildren(el('strong', {class: `status-${status.status}`}, status.status), ` · ${Math.round(status.progress)} %`,
                         status.message ? ` · ${status.message}` : '');
    overall.value = status.progress;
    stages.replaceChildren(...(status.stages || []).map((s) => el('tr', {'data-stage': s.name},
      el('th', {scope: 'row'}, s.name), el('td', {class: `status-${s.status}`}, s.status),
      el('td', {}, el('progress', {max: 100, value: s.progress, 'aria-label': `${s.name} progress`}), ` ${Math.round(s.progress)} %`),
      el('td', {}, s.tasks ? `${s.tasks_done ?? 0} / ${s.tasks}` : ''), el('td', {}, s.message || ''))));
    if (stageSelect.options.length === 0) {
      for (const s of status.stages || []) stageSelect.append(el('option', {value: s.name}, s.name));
    }
    document.getElementById('cancel').disabled = TERMINAL.has(status.status);
  };
  try {
    show(await json('GET', `/jobs/${id}`));
    const text = await (await request('GET', `/jobs/${id}/log`)).text();
    logLines.push(...text.split('\n').filter(Boolean));
    log.textContent = logLines.slice(-200).join('\n');
  } catch (e) {
    return main.append(errorBox(e));
  }
  // Live: the event stream replays the log from its start, so the fetched log is replaced.
  if (!TERMINAL.has(lastStatus.status)) {
    while (!abort.signal.aborted && !TERMINAL.has(lastStatus.status)) {
      logLines.length = 0;  // every connection replays the whole log
      try {
        await readEvents(`/jobs/${id}/events`, (type, data) => {
          if (type === 'status') show(JSON.parse(data));
          if (type === 'log') {
            logLines.push(data);
            log.textContent = logLines.slice(-200).join('\n');
            log.scrollTop = log.scrollHeight;
          }
        }, abort.signal);
      } catch (e) {
        if (abort.signal.aborted) return;
        await new Promise((ok) => setTimeout(ok, 2000));  // the server restarted: reconnect
      }
      if (!abort.signal.aborted) show(await json('GET', `/jobs/${id}`));
    }
    if (abort.signal.aborted) return;
    announce(`Job ${lastStatus.status}`);
  }
  if (lastStatus.status === 'successful') await showResults(id, lastStatus, results);
}

async function showResults(id, status, area) {
  const base = `/jobs/${id}/results`;
  const list = await json('GET', base);
  const names = new Set((list.artifacts || []).map((a) => a.name));
  area.replaceChildren(el('h2', {id: 'results-title'}, 'Results'));
  const links = el('p');
  area.append(links);
  if (names.has('report.html')) {
    // The report opens from a blob URL: a plain link could not send the token.
    const html = await (await request('GET', `${base}/report.html`)).blob();
    links.append(el('a', {id: 'report-link', href: URL.createObjectURL(new Blob([html], {type: 'text/html'})),
                          target: '_blank', rel: 'noopener'}, 'Open the accuracy report'), ' ');
  }
  if (names.has('tiles/tileset.json')) {
    links.append('3D Tiles for portals: ', el('code', {}, `${location.origin}${base}/tileset.json`));
  }
  if (!names.has('model.glb')) return area.append(el('p', {class: 'muted'}, 'This job made no model.glb.'));
  const canvas = el('canvas', {id: 'viewer', tabindex: 0, role: 'img',
                               'aria-label': 'the textured model; drag or use the arrow keys to move the view'});
  const heat = el('input', {type: 'checkbox', id: 'toggle-heatmap', disabled: !names.has('cmd.glb')});
  const cams = el('input', {type: 'checkbox', id: 'toggle-cameras', checked: true, disabled: !names.has('sfm/images.txt')});
  const legend = el('p', {class: 'legend'}, 'Camera centres:');
  const info = el('p', {id: 'viewer-info', class: 'muted', role: 'status'}, 'Loading the model…');
  area.append(el('p', {}, heat, el('label', {for: 'toggle-heatmap'}, 'Cloud-to-mesh heat map (cmd.glb, blue 0 m → red ≥ 1 m)'),
                 ' ', cams, el('label', {for: 'toggle-cameras'}, 'Camera positions')),
              el('div', {class: 'viewer'}, canvas), legend, info);
  const viewer = new JobViewer(canvas);
  try {
    const model = await viewer.loadModel(`${base}/model.glb`);
    info.textContent = `${Math.round(model.triangles).toLocaleString()} triangles${model.textured ? ', textured' : ''}.`;
    if (names.has('sfm/images.txt')) {
      const platformOf = await platformLookup(status.dataset);
      const counts = await viewer.loadCameras(`${base}/sfm/images.txt`, platformOf);
      for (const [platform, count] of Object.entries(counts)) {
        legend.append(el('span', {style: `background:${PLATFORM_COLOURS[platform]}`}), `${platform} (${count})`);
      }
    }
    heat.addEventListener('change', async () => {
      if (heat.checked && !viewer.layers.heatmap) await viewer.loadHeatMap(`${base}/cmd.glb`);
      viewer.show('heatmap', heat.checked);
    });
    cams.addEventListener('change', () => viewer.show('cameras', cams.checked));
    canvas.dataset.ready = 'true';
    announce('Model loaded');
  } catch (e) {
    info.replaceChildren(errorBox(e));
  }
}

// image file → platform, from the dataset's manifest (sensor → platform).
async function platformLookup(datasetId) {
  try {
    const manifest = await json('GET', `/v1/datasets/${datasetId}/manifest`);
    const bySensor = new Map((manifest.sensors || []).map((s) => [s.id, s.platform]));
    const byImage = new Map((manifest.images || []).map((i) => [i.file, bySensor.get(i.sensor)]));
    return (name) => byImage.get(name);
  } catch {
    return () => undefined;
  }
}

// ---- comparisons (issue [G]: the same block with different platform subsets) -------------------
async function comparisonsPage() {
  const list = el('div', {}, el('p', {}, 'Loading…'));
  const form = el('form', {id: 'compare'});
  page('Comparisons', el('p', {class: 'muted'},
    'Several successful jobs of one block, typically run with the platforms aerial, aerial + mms and all three, side by side: the cloud-to-mesh distance per region.'),
    form, el('h2', {}, 'Earlier comparisons'), list);
  try {
    const [jobs, earlier] = await Promise.all([json('GET', '/jobs?status=successful&limit=100'),
                                               json('GET', '/v1/comparisons?limit=100')]);
    const status = el('div');
    const boxes = (jobs.jobs || []).map((j) => {
      const platforms = (j.options && j.options.platforms) ? j.options.platforms.join(' + ') : 'all platforms';
      return el('div', {}, el('input', {type: 'checkbox', id: `cmp-${j.jobID}`, value: j.jobID}),
                el('label', {for: `cmp-${j.jobID}`}, `${j.jobID} (${platforms}; dataset ${j.dataset || '?'})`));
    });
    form.replaceChildren(el('fieldset', {}, el('legend', {}, 'Successful jobs to compare (2–12, one block)'),
                            boxes.length ? boxes : el('p', {class: 'muted'}, 'No successful jobs yet.')),
                         el('p', {}, el('button', {type: 'submit', class: 'primary', disabled: boxes.length < 2}, 'Compare')), status);
    form.onsubmit = async (event) => {
      event.preventDefault();
      const chosen = [...form.querySelectorAll('input:checked')].map((c) => c.value);
      try {
        const made = await json('POST', '/v1/comparisons', {jobs: chosen});
        location.hash = `#/comparisons/${made.id}`;
      } catch (e) {
        status.replaceChildren(errorBox(e));
      }
    };
    const items = earlier.items || [];
    list.replaceChildren(items.length ? el('ul', {}, items.map((c) => el('li', {},
      el('a', {href: `#/comparisons/${c.id}`}, c.id), ` · ${c.block || ''} · ${(c.labels || []).join(' | ')} · ${when(c.created)}`)))
      : el('p', {class: 'muted'}, 'None yet.'));
  } catch (e) {
    list.replaceChildren(errorBox(e));
  }
}

function fixed(value) {
  return typeof value === 'number' ? value.toFixed(3) : '–';
}

function cellText(cell) {
  return cell ? `${cell.mean_m.toFixed(3)} / ${cell.median_m.toFixed(3)} / ${cell.p90_m.toFixed(3)}` : '–';
}

async function comparisonPage(id) {
  const c = await json('GET', `/v1/comparisons/${encodeURIComponent(id)}`);
  const columns = c.columns || [];
  const row = (r) => el('tr', {}, el('th', {scope: 'row'}, r.name),
    (r.cells || []).map((cell, i) => el('td', {}, i === r.best_column ? el('strong', {}, cellText(cell)) : cellText(cell))),
    el('td', {}, r.trend), el('td', {}, typeof r.change_m === 'number' ? r.change_m.toFixed(3) : ''));
  const links = el('p');
  page(`Comparison ${id}`, el('p', {}, `Block ${c.block}; cloud-to-mesh distance mean / median / P90 in metres (best in bold).`),
    el('table', {id: 'comparison'},
       el('thead', {}, el('tr', {}, el('th', {scope: 'col'}, 'Region'),
          columns.map((col) => el('th', {scope: 'col'}, el('a', {href: `#/jobs/${col.job}`}, col.label))),
          el('th', {scope: 'col'}, 'Trend'), el('th', {scope: 'col'}, 'Change (m)'))),
       el('tbody', {}, (c.regions || []).map(row), c.overall ? row(c.overall) : null)),
    el('h2', {}, 'Per job'),
    el('table', {}, el('thead', {}, el('tr', {}, ['Job', 'Platforms', 'Registered images', 'Check-point RMSE (m)', 'Reprojection RMSE (px)'].map((h) => el('th', {scope: 'col'}, h)))),
       el('tbody', {}, columns.map((col) => el('tr', {}, el('td', {}, col.label), el('td', {}, (col.platforms || []).join(' + ')),
         el('td', {}, Object.entries(col.images || {}).map(([p, n]) => `${p} ${n.registered}/${n.total}`).join(', ')),
         el('td', {}, fixed(col.check_points_rmse_m)), el('td', {}, fixed(col.reprojection_rmse_px)))))),
    links);
  try {
    const html = await (await request('GET', `/v1/comparisons/${encodeURIComponent(id)}/report.html`)).blob();
    links.append(el('a', {href: URL.createObjectURL(new Blob([html], {type: 'text/html'})), target: '_blank', rel: 'noopener'},
                      'Open the comparison report (plots)'));
  } catch { /* an older comparison without a page */ }
}

// ---- routing ----------------------------------------------------------------------------------
async function route() {
  leavePage();
  leavePage = () => {};
  const hash = location.hash || '#/jobs';
  const signOut = document.getElementById('sign-out');
  signOut.hidden = !token();
  if (!token() && hash !== '#/signin') {
    location.hash = '#/signin';
    return;
  }
  try {
    const job = hash.match(/^#\/jobs\/([^/]+)$/);
    const comparison = hash.match(/^#\/comparisons\/([^/]+)$/);
    if (hash === '#/signin') signInPage();
    else if (hash === '#/datasets') await datasetsPage();
    else if (hash === '#/comparisons') await comparisonsPage();
    else if (comparison) await comparisonPage(decodeURIComponent(comparison[1]));
    else if (job) await jobPage(decodeURIComponent(job[1]));
    else await jobsPage();
  } catch (e) {
    if (e instanceof ApiError && e.status === 401) {
      clearToken();
      location.hash = '#/signin';
      return;
    }
    main.append(errorBox(e));
  }
}

document.getElementById('sign-out').addEventListener('click', () => {
  clearToken();
  location.hash = '#/signin';
});
window.addEventListener('hashchange', route);
route();
