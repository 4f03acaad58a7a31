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
  // Without entries (a browser without the FileSystem API, or files made by a script) only plain
  // files come through: an archive still does.
  if (entries.length === 0) return filesFromInput(dataTransfer.files);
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
// A .tar, .tar.gz or .zip of the block folder: block.json is read out of it in the browser (the
// dataset is created from it), then the archive goes whole to POST /v1/datasets/{id}/archive,
// which stores the entries the manifest expects. Neither reader holds the archive in memory: a
// survey block is gigabytes.
export function isArchive(file) {
  return /\.(tar|tar\.gz|tgz|zip)$/i.test(file.name);
}

const isZip = (file) => /\.zip$/i.test(file.name);
const BLOCK_JSON = /^(\.\/)?([^/]+\/)?block\.json$/;

// The text of the archive's block.json (at its top or one folder below), or null.
export async function blockJsonFromArchive(file) {
  try {
    return await (isZip(file) ? blockJsonFromZip(file) : blockJsonFromTar(file));
  } catch (e) {
    // A truncated or damaged archive reads past its end: that is "no block.json", not a crash.
    if (e instanceof RangeError) return null;
    throw e;
  }
}

// Sequential reads of exactly n bytes from a stream (null at its end), skipping without keeping.
function streamReader(stream) {
  const reader = stream.getReader();
  let pending = new Uint8Array(0);
  const fill = async (n) => {
    while (pending.length < n) {
      const {done, value} = await reader.read();
      if (done) return false;
      const joined = new Uint8Array(pending.length + value.length);
      joined.set(pending);
      joined.set(value, pending.length);
      pending = joined;
    }
    return true;
  };
  return {
    async read(n) {
      if (!await fill(n)) return null;
      const out = pending.slice(0, n);
      pending = pending.subarray(n);
      return out;
    },
    async skip(n) {
      while (n > 0) {
        if (pending.length === 0 && !await fill(1)) return;
        const step = Math.min(n, pending.length);
        pending = pending.subarray(step);
        n -= step;
      }
    },
    cancel: () => reader.cancel().catch(() => {}),
  };
}

export async function blockJsonFromTar(file) {
  let stream = file.stream();
  if (/(gz|tgz)$/i.test(file.name)) stream = stream.pipeThrough(new DecompressionStream('gzip'));
  const input = streamReader(stream);
  const text = (bytes, from, length) => {
    const raw = bytes.subarray(from, from + length);
    const end = raw.indexOf(0);
    return new TextDecoder().decode(end < 0 ? raw : raw.subarray(0, end));
  };
  try {
    let longName = null;
    for (;;) {
      const header = await input.read(512);
      if (!header) return null;
      const name = text(header, 0, 100);
      if (!name) return null;  // the two zero blocks at the end
      const size = parseInt(text(header, 124, 12).trim() || '0', 8);
      if (!Number.isFinite(size) || size < 0) return null;
      const type = String.fromCharCode(header[156] || 48);
      const prefix = text(header, 257, 6).startsWith('ustar') ? text(header, 345, 155) : '';
      const path = longName || (prefix ? `${prefix}/${name}` : name);
      longName = null;
      const padded = Math.ceil(size / 512) * 512;
      const regular = type === '0' || type === '\0';
      if (type === 'L' || type === 'x' || (regular && BLOCK_JSON.test(path))) {
        const data = await input.read(padded);
        if (!data) return null;
        const value = new TextDecoder().decode(data.subarray(0, size));
        if (regular) return value;
        if (type === 'L') longName = value.replace(/\0+$/, '');  // GNU long name of the next entry
        // POSIX pax header of the next entry: "<length> path=<name>\n" records.
        if (type === 'x') longName = /(?:^|\n)\d+ path=([^\n]*)\n/.exec(value)?.[1] ?? null;
      } else {
        await input.skip(padded);
      }
    }
  } finally {
    input.cancel();
  }
}

// Zip: the central directory at the end names every entry with its local header's offset, so
// only the tail, one local header and block.json itself are read (zip64 included: blocks reach
// gigabytes).
export async function blockJsonFromZip(file) {
  const bytesAt = async (from, length) =>
    new DataView(await file.slice(from, from + length).arrayBuffer());
  const tailLength = Math.min(file.size, 22 + 65535 + 20);  // EOCD + longest comment + zip64 locator
  const tail = await bytesAt(file.size - tailLength, tailLength);
  let eocd = -1;
  for (let at = tail.byteLength - 22; at >= 0; at--) {
    if (tail.getUint32(at, true) === 0x06054b50) { eocd = at; break; }
  }
  if (eocd < 0) return null;
  let entries = tail.getUint16(eocd + 10, true);
  let directoryOffset = tail.getUint32(eocd + 16, true);
  let directorySize = tail.getUint32(eocd + 12, true);
  if ((directoryOffset === 0xffffffff || directorySize === 0xffffffff || entries === 0xffff) &&
      eocd >= 20 &&
      tail.getUint32(eocd - 20, true) === 0x07064b50) {
    const record = await bytesAt(Number(tail.getBigUint64(eocd - 12, true)), 56);
    if (record.getUint32(0, true) !== 0x06064b50) return null;
    entries = Number(record.getBigUint64(32, true));
    directorySize = Number(record.getBigUint64(40, true));
    directoryOffset = Number(record.getBigUint64(48, true));
  }
  if (directoryOffset + directorySize > file.size) return null;
  const directory = await bytesAt(directoryOffset, directorySize);
  const decoder = new TextDecoder();
  for (let at = 0, i = 0; i < entries && at + 46 <= directory.byteLength; i++) {
    if (directory.getUint32(at, true) !== 0x02014b50) return null;
    const method = directory.getUint16(at + 10, true);
    let compressed = directory.getUint32(at + 20, true);
    let size = directory.getUint32(at + 24, true);
    const nameLength = directory.getUint16(at + 28, true);
    const extraLength = directory.getUint16(at + 30, true);
    const commentLength = directory.getUint16(at + 32, true);
    let local = directory.getUint32(at + 42, true);
    const name = decoder.decode(new Uint8Array(directory.buffer, directory.byteOffset + at + 46, nameLength));
    // Zip64: the 32-bit fields that read 0xffffffff are in extra field 0x0001, in this order.
    for (let x = at + 46 + nameLength; x + 4 <= at + 46 + nameLength + extraLength;) {
      const id = directory.getUint16(x, true);
      const length = directory.getUint16(x + 2, true);
      if (id === 0x0001) {
        let v = x + 4;
        const next = () => { const value = Number(directory.getBigUint64(v, true)); v += 8; return value; };
        if (size === 0xffffffff) size = next();
        if (compressed === 0xffffffff) compressed = next();
        if (local === 0xffffffff) local = next();
      }
      x += 4 + length;
    }
    at += 46 + nameLength + extraLength + commentLength;
    if (!BLOCK_JSON.test(name)) continue;
    const header = await bytesAt(local, 30);
    if (header.getUint32(0, true) !== 0x04034b50) return null;
    const start = local + 30 + header.getUint16(26, true) + header.getUint16(28, true);
    const data = file.slice(start, start + compressed);
    if (method === 0) return data.text();
    if (method === 8) {
      return new Response(data.stream().pipeThrough(new DecompressionStream('deflate-raw'))).text();
    }
    throw new Error(`${file.name}: block.json is compressed with zip method ${method}; ` +
                    'only stored (0) and deflate (8) are read');
  }
  return null;
}

// onProgress(sentBytes, totalBytes). XMLHttpRequest: fetch reports no upload progress.
export async function uploadArchive(file, {onDataset, onProgress} = {}) {
  const manifest = await blockJsonFromArchive(file);
  if (!manifest) throw new Error(`${file.name} has no block.json at its top (or one folder below)`);
  const dataset = await json('POST', '/v1/datasets', manifest);
  if (onDataset) onDataset(dataset);
  await new Promise((resolve, reject) => {
    const xhr = new XMLHttpRequest();
    xhr.open('POST', `/v1/datasets/${dataset.id}/archive`);
    for (const [key, value] of Object.entries(authHeaders())) xhr.setRequestHeader(key, value);
    xhr.setRequestHeader('Content-Type', isZip(file) ? 'application/zip'
      : /gz$/i.test(file.name) ? 'application/gzip' : 'application/x-tar');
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
