// Uploads a block folder through the resumable chunked upload API: POST /v1/datasets with the
// folder's block.json, then every file the server still expects as PUT chunks with
// Content-Range from the server's stored offset (so a reload or a lost connection resumes where
// the server stopped), several files at once, then POST /v1/datasets/{id}/commit.
import {ApiError, authHeaders, json, request} from './api.js';

export const CHUNK_BYTES = 8 << 20;
export const PARALLEL_FILES = 4;

// Files of a dropped folder: DataTransfer items walked as FileSystemEntry trees. Paths are
// relative to the dropped folder (its own name removed), as <input webkitdirectory> gives them.
export async function filesFromDrop(dataTransfer) {
  const entries = [...dataTransfer.items].map((item) => item.webkitGetAsEntry && item.webkitGetAsEntry())
    .filter(Boolean);
  const out = [];
  const walk = async (entry, prefix) => {
    if (entry.isFile) {
      const file = await new Promise((ok, fail) => entry.file(ok, fail));
      out.push({path: prefix + entry.name, file});
      return;
    }
    const reader = entry.createReader();
    for (;;) {
      const batch = await new Promise((ok, fail) => reader.readEntries(ok, fail));
      if (!batch.length) break;
      for (const child of batch) await walk(child, `${prefix}${entry.name}/`);
    }
  };
  for (const entry of entries) await walk(entry, '');
  return stripCommonFolder(out);
}

export function filesFromInput(fileList) {
  return stripCommonFolder([...fileList].map((file) => ({path: file.webkitRelativePath || file.name, file})));
}

// A dropped or chosen folder `myblock/` gives `myblock/block.json`: the block's paths start below.
export function stripCommonFolder(items) {
  const hasBlock = items.find((i) => i.path === 'block.json');
  if (hasBlock) return items;
  const manifest = items.find((i) => /^[^/]+\/block\.json$/.test(i.path));
  if (!manifest) return items;
  const prefix = manifest.path.slice(0, manifest.path.indexOf('/') + 1);
  return items.filter((i) => i.path.startsWith(prefix)).map((i) => ({...i, path: i.path.slice(prefix.length)}));
}

// onFile(path, sentBytes, totalBytes, state) reports per-file progress; state is
// 'waiting' | 'uploading' | 'done' | 'error: …'.
export async function uploadBlock(items, {onDataset, onFile, signal} = {}) {
  const byPath = new Map(items.map((i) => [i.path, i.file]));
  const manifest = byPath.get('block.json');
  if (!manifest) throw new Error('the folder has no block.json at its top (or one folder below)');
  const dataset = await json('POST', '/v1/datasets', await manifest.text());
  if (onDataset) onDataset(dataset);
  const expected = dataset.files || [];
  const missing = expected.filter((f) => !f.complete && !byPath.has(f.path)).map((f) => f.path);
  if (missing.length) {
    throw new Error(`the folder lacks ${missing.length} file(s) block.json names: ${missing.slice(0, 5).join(', ')}`);
  }
  const queue = expected.filter((f) => !f.complete);
  for (const f of expected) onFile(f.path, f.complete ? byPath.get(f.path)?.size ?? 0 : 0,
                                   byPath.get(f.path)?.size ?? 0, f.complete ? 'done' : 'waiting');
  const failures = [];
  const worker = async () => {
    for (let next = queue.shift(); next; next = queue.shift()) {
      try {
        await uploadFile(dataset.id, next.path, byPath.get(next.path), next.stored_bytes || 0,
                         onFile, signal);
      } catch (e) {
        failures.push(`${next.path}: ${e.message}`);
        onFile(next.path, 0, byPath.get(next.path).size, `error: ${e.message}`);
      }
    }
  };
  await Promise.all(Array.from({length: PARALLEL_FILES}, worker));
  if (failures.length) throw new Error(`${failures.length} file(s) failed: ${failures[0]}`);
  return json('POST', `/v1/datasets/${dataset.id}/commit`);
}

function encodePath(path) {
  return path.split('/').map(encodeURIComponent).join('/');
}

async function uploadFile(datasetId, path, file, storedBytes, onFile, signal) {
  const url = `/v1/datasets/${datasetId}/files/${encodePath(path)}`;
  let offset = storedBytes;
  onFile(path, offset, file.size, 'uploading');
  if (file.size === 0) {
    await request('PUT', url, {body: new Blob([]), signal});
  }
  while (offset < file.size) {
    const end = Math.min(file.size, offset + CHUNK_BYTES);
    try {
      await request('PUT', url, {body: file.slice(offset, end), signal,
                                 headers: {'Content-Range': `bytes ${offset}-${end - 1}/${file.size}`}});
      offset = end;
    } catch (e) {
      // 409: the server holds a different offset (another tab, an earlier attempt): resume there.
      if (!(e instanceof ApiError) || e.status !== 409 || !e.problem ||
          typeof e.problem.stored_bytes !== 'number') throw e;
      offset = e.problem.stored_bytes;
    }
    onFile(path, offset, file.size, 'uploading');
  }
  onFile(path, file.size, file.size, 'done');
}

// ---- archives -----------------------------------------------------------------------------------
// A .tar or .tar.gz of the block folder: block.json is read out of it in the browser (the dataset
// is created from it), then the archive goes whole to POST /v1/datasets/{id}/archive, which
// stores the entries the manifest expects. (A .zip would need its own reader; use a folder.)
export function isArchive(file) {
  return /\.(tar|tar\.gz|tgz)$/i.test(file.name);
}

// The text of the archive's block.json (at its top or one folder below), or null.
export async function blockJsonFromTar(file) {
  let stream = file.stream();
  if (/(gz|tgz)$/i.test(file.name)) stream = stream.pipeThrough(new DecompressionStream('gzip'));
  const bytes = new Uint8Array(await new Response(stream).arrayBuffer());
  const text = (from, length) => {
    const raw = bytes.subarray(from, from + length);
    const end = raw.indexOf(0);
    return new TextDecoder().decode(end < 0 ? raw : raw.subarray(0, end));
  };
  let longName = null;
  for (let at = 0; at + 512 <= bytes.length;) {
    const name = text(at, 100);
    if (!name) break;  // the two zero blocks at the end
    const size = parseInt(text(at + 124, 12).trim() || '0', 8);
    const type = String.fromCharCode(bytes[at + 156] || 48);
    const prefix = text(at + 257, 6).startsWith('ustar') ? text(at + 345, 155) : '';
    let path = longName || (prefix ? `${prefix}/${name}` : name);
    longName = null;
    const data = at + 512;
    if (type === 'L') {
      longName = text(data, size);  // GNU long name of the next entry
    } else if (type === '0' || type === '\0') {
      path = path.replace(/^\.\//, '');
      if (/^([^/]+\/)?block\.json$/.test(path)) return new TextDecoder().decode(bytes.subarray(data, data + size));
    }
    at = data + Math.ceil(size / 512) * 512;
  }
  return null;
}

// onProgress(sentBytes, totalBytes). XMLHttpRequest: fetch reports no upload progress.
export async function uploadArchive(file, {onDataset, onProgress} = {}) {
  const manifest = await blockJsonFromTar(file);
  if (!manifest) throw new Error(`${file.name} has no block.json at its top (or one folder below)`);
  const dataset = await json('POST', '/v1/datasets', manifest);
  if (onDataset) onDataset(dataset);
  await new Promise((resolve, reject) => {
    const xhr = new XMLHttpRequest();
    xhr.open('POST', `/v1/datasets/${dataset.id}/archive`);
    for (const [key, value] of Object.entries(authHeaders())) xhr.setRequestHeader(key, value);
    xhr.setRequestHeader('Content-Type', /gz$/i.test(file.name) ? 'application/gzip' : 'application/x-tar');
    xhr.upload.onprogress = (e) => onProgress && onProgress(e.loaded, e.total || file.size);
    xhr.onload = () => {
      if (xhr.status >= 200 && xhr.status < 300) return resolve();
      let problem = null;
      try { problem = JSON.parse(xhr.responseText); } catch { /* not JSON */ }
      reject(new ApiError(xhr.status, problem));
    };
    xhr.onerror = () => reject(new Error(`the upload of ${file.name} broke off`));
    xhr.send(file);
  });
  if (onProgress) onProgress(file.size, file.size);
  return json('POST', `/v1/datasets/${dataset.id}/commit`);
}
