#!/usr/bin/env node
// Validates recorded HTTP responses against the response schemas of an OpenAPI 3.1 document, so
// that the server and api/openapi.yaml cannot drift apart.
//
//   node tools/validate-responses.mjs api/openapi.yaml RECORDED.jsonl
//
// Each line of RECORDED.jsonl: {"method", "path", "status", "content_type", "body"}, where path
// is the concrete request path (query allowed, e.g. /jobs/abc/results?x=1) and body the parsed
// JSON (or a string, or null for no body). For each line the script finds the path template and
// operation, the response for the status (exact, then "4XX"-style range, then "default"), the
// media type, and validates the body with ajv against its schema, $refs resolved (local
// components and external JSON Schema files). Any mismatch, unknown path/method/status/media
// type, or a body where the spec has no schema counts as a failure.
// Exit: 0 all valid; 1 some failed; 2 usage, unreadable input or a broken spec.
//
// Path parameters are one segment, except those marked `x-multi-segment: true` in the spec
// (file paths, artifact names), which may span the rest of the path when they come last.

import fs from 'node:fs';
import path from 'node:path';
import { pathToFileURL } from 'node:url';
import { createRequire } from 'node:module';

const require = createRequire(import.meta.url);
const yaml = require('js-yaml');
const Ajv = require('ajv').default;
const addFormats = require('ajv-formats').default;

function die(message) {
  console.error(`validate-responses: ${message}`);
  process.exit(2);
}

const METHODS = ['get', 'put', 'post', 'delete', 'options', 'head', 'patch', 'trace'];

function loadDocument(file) {
  const text = fs.readFileSync(file, 'utf8');
  return file.endsWith('.json') ? JSON.parse(text) : yaml.load(text);
}

function decodePointerToken(token) {
  return decodeURIComponent(token).replace(/~1/g, '/').replace(/~0/g, '~');
}

function encodePointerToken(token) {
  return String(token).replace(/~/g, '~0').replace(/\//g, '~1');
}

// Follows local '#/...' refs of OpenAPI objects (responses, parameters); returns [object, pointer].
function resolveLocal(spec, object, pointer) {
  const seen = new Set();
  while (object && typeof object === 'object' && typeof object.$ref === 'string') {
    const ref = object.$ref;
    if (!ref.startsWith('#/')) die(`only local $refs are supported for OpenAPI objects: ${ref}`);
    if (seen.has(ref)) die(`$ref cycle at ${ref}`);
    seen.add(ref);
    pointer = ref.slice(1);
    object = ref
      .slice(2)
      .split('/')
      .reduce((node, token) => (node == null ? undefined : node[decodePointerToken(token)]), spec);
    if (object === undefined) die(`unresolved $ref ${ref}`);
  }
  return [object, pointer];
}

// Collects every external file a schema tree refers to (relative to baseFile), recursively.
function collectExternalFiles(node, baseFile, found) {
  if (Array.isArray(node)) {
    node.forEach((n) => collectExternalFiles(n, baseFile, found));
  } else if (node && typeof node === 'object') {
    for (const [key, value] of Object.entries(node)) {
      if (key === '$ref' && typeof value === 'string' && !value.startsWith('#')) {
        const file = path.resolve(path.dirname(baseFile), value.split('#')[0]);
        if (!found.has(file)) {
          if (!fs.existsSync(file)) die(`${baseFile}: $ref to missing file ${value}`);
          const doc = loadDocument(file);
          found.set(file, doc);
          collectExternalFiles(doc, file, found);
        }
      } else {
        collectExternalFiles(value, baseFile, found);
      }
    }
  }
}

function segmentsOf(p) {
  return p.split('/').filter((s, i) => i > 0 || s !== '');
}

// Templates with their segments; a parameter segment knows whether it may span segments.
function buildTemplates(spec) {
  const templates = [];
  for (const [template, item] of Object.entries(spec.paths || {})) {
    const multi = new Set();
    const params = [...(item.parameters || [])];
    for (const m of METHODS) if (item[m]) params.push(...(item[m].parameters || []));
    for (const p of params) {
      const [param] = resolveLocal(spec, p, '');
      if (param && param.in === 'path' && param['x-multi-segment']) multi.add(param.name);
    }
    const segments = segmentsOf(template).map((s) => {
      const m = /^\{(.+)\}$/.exec(s);
      return m ? { param: m[1], multi: multi.has(m[1]) } : { literal: s };
    });
    templates.push({ template, item, segments });
  }
  return templates;
}

function matchTemplate(t, segments) {
  const ts = t.segments;
  for (let i = 0; i < ts.length; i++) {
    const s = ts[i];
    const last = i === ts.length - 1;
    if (i >= segments.length) return null;
    if (s.literal !== undefined) {
      if (s.literal !== segments[i]) return null;
    } else if (last && s.multi) {
      return { literals: ts.filter((x) => x.literal !== undefined).length, spans: true };
    } else if (segments[i] === '') {
      return null;
    }
  }
  if (ts.length !== segments.length) return null;
  return { literals: ts.filter((x) => x.literal !== undefined).length, spans: false };
}

// The best template: most literal segments, single-segment matches before spanning ones.
function findTemplate(templates, requestPath) {
  const segments = segmentsOf(requestPath.split('?')[0].split('#')[0]);
  let best = null;
  for (const t of templates) {
    const m = matchTemplate(t, segments);
    if (!m) continue;
    const score = m.literals * 2 + (m.spans ? 0 : 1);
    if (!best || score > best.score) best = { t, score };
  }
  return best ? best.t : null;
}

function findResponse(responses, status) {
  const code = String(status);
  if (responses[code]) return [responses[code], code];
  const range = `${code[0]}XX`;
  if (responses[range]) return [responses[range], range];
  if (responses.default) return [responses.default, 'default'];
  return [null, null];
}

function main() {
  const [specArg, recordedArg] = process.argv.slice(2);
  if (!specArg || !recordedArg) die('usage: validate-responses.mjs OPENAPI.yaml RECORDED.jsonl');
  const specFile = path.resolve(specArg);
  let spec;
  try {
    spec = loadDocument(specFile);
  } catch (e) {
    die(`cannot read ${specArg}: ${e.message}`);
  }
  if (!spec || !spec.paths) die(`${specArg} has no paths`);

  // Ajv (draft-07 dialect, which the inline OpenAPI schemas here stay within) with the spec and
  // every external schema file registered under their file URLs, so relative $refs resolve.
  const ajv = new Ajv({ strict: false, allErrors: true, validateSchema: false });
  addFormats(ajv);
  ajv.addFormat('binary', true);
  const specId = pathToFileURL(specFile).href;
  ajv.addSchema(
    {
      $id: specId,
      components: spec.components || {},
      paths: spec.paths,
      'x-unmatched-responses': spec['x-unmatched-responses'] || {},
    },
    specId,
  );
  const external = new Map();
  collectExternalFiles(spec, specFile, external);
  for (const [file, doc] of external) {
    const id = pathToFileURL(file).href;
    // The file URL as $id makes the file's own '#/definitions/...' refs resolve inside it.
    ajv.addSchema({ ...doc, $id: id });
  }

  let lines;
  try {
    lines = fs.readFileSync(recordedArg, 'utf8').split('\n').filter((l) => l.trim() !== '');
  } catch (e) {
    die(`cannot read ${recordedArg}: ${e.message}`);
  }

  const templates = buildTemplates(spec);
  const compiled = new Map();
  const failures = [];
  const covered = new Set();
  lines.forEach((line, index) => {
    const where = `line ${index + 1}`;
    let rec;
    try {
      rec = JSON.parse(line);
    } catch (e) {
      failures.push(`${where}: not JSON: ${e.message}`);
      return;
    }
    const method = String(rec.method || '').toLowerCase();
    const label = `${where}: ${String(rec.method).toUpperCase()} ${rec.path} -> ${rec.status}`;
    const t = findTemplate(templates, String(rec.path || ''));
    const operation = t ? t.item[method] : undefined;
    let responseRef;
    let key;
    let basePointer;
    let coverage;
    if (!operation) {
      // Unknown path (404) or method (405): the spec's x-unmatched-responses describe them.
      const unmatched = spec['x-unmatched-responses'] || {};
      const expected = t ? '405' : '404';
      if (String(rec.status) !== expected || !unmatched[expected]) {
        return failures.push(
          t ? `${label}: ${t.template} has no ${method} operation`
            : `${label}: no path template in the spec matches`);
      }
      [responseRef, key] = [unmatched[expected], expected];
      basePointer = `/x-unmatched-responses/${expected}`;
      coverage = `unmatched ${expected}`;
    } else {
      const [responses] = resolveLocal(spec, operation.responses || {}, '');
      [responseRef, key] = findResponse(responses, rec.status);
      if (!responseRef) {
        return failures.push(
          `${label}: ${t.template} ${method} documents no ${rec.status} response`);
      }
      basePointer = `/paths/${encodePointerToken(t.template)}/${method}/responses/${key}`;
      coverage = `${method} ${t.template} ${key}`;
    }
    const [response, responsePointer] = resolveLocal(spec, responseRef, basePointer);
    const contentType = String(rec.content_type || '').split(';')[0].trim().toLowerCase();
    const hasBody = !(rec.body === null || rec.body === undefined || rec.body === '');
    const content = response.content || {};
    // HEAD, 204 and 304 answers never have a body, whatever Content-Type they announce.
    const bodyless = method === 'head' || rec.status === 204 || rec.status === 304;
    if (!hasBody && (!contentType || bodyless)) {
      covered.add(coverage);
      return;
    }
    const media = content[contentType];
    if (!media) {
      const known = Object.keys(content).join(', ') || 'no body';
      return failures.push(`${label}: content type '${contentType}' not in the spec (${known})`);
    }
    if (!media.schema) return failures.push(`${label}: the spec has no schema for ${contentType}`);
    let body = rec.body;
    if (typeof body === 'string' && contentType.includes('json')) {
      try {
        body = JSON.parse(body);
      } catch (e) {
        return failures.push(`${label}: body is not JSON: ${e.message}`);
      }
    }
    const schemaPointer = `${responsePointer}/content/${encodePointerToken(contentType)}/schema`;
    let validate = compiled.get(schemaPointer);
    if (!validate) {
      try {
        validate = ajv.compile({ $ref: `${specId}#${schemaPointer}` });
      } catch (e) {
        die(`cannot compile the schema at ${schemaPointer}: ${e.message}`);
      }
      compiled.set(schemaPointer, validate);
    }
    if (!validate(body)) {
      const errors = validate.errors
        .slice(0, 5)
        .map((e) => `${e.instancePath || '(body)'} ${e.message}` +
          (e.params && e.params.additionalProperty ? ` '${e.params.additionalProperty}'` : ''))
        .join('; ');
      return failures.push(`${label}: body does not match ${schemaPointer}: ${errors}`);
    }
    covered.add(coverage);
  });

  for (const f of failures) console.log(`FAIL ${f}`);
  console.log(
    `validate-responses: ${lines.length} responses, ${lines.length - failures.length} valid, ` +
      `${failures.length} failed; ${covered.size} documented responses covered`,
  );
  process.exit(failures.length ? 1 : 0);
}

main();
