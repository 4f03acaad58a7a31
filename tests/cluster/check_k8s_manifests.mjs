// Validates every document of the Kubernetes manifests in a folder against the Kubernetes
// OpenAPI schemas shipped by the npm package kubernetes-models (generated from the Kubernetes
// API's OpenAPI definitions, checked offline), and prints the parsed documents as JSON on
// stdout for the cross-reference checks of test_k8s_manifests.py.
//   node check_k8s_manifests.mjs DIR     exit 0 valid, 1 invalid (errors on stderr), 2 usage
import fs from "node:fs";
import path from "node:path";
import { createRequire } from "node:module";

const dir = process.argv[2];
if (!dir) {
  console.error("usage: check_k8s_manifests.mjs DIR");
  process.exit(2);
}
// tools/node_modules holds the pinned packages (tools/package.json).
const tools = path.resolve(path.dirname(new URL(import.meta.url).pathname), "../../tools");
const require = createRequire(path.join(tools, "package.json"));
const yaml = require("js-yaml");

// The OpenAPI schemas leave unknown fields allowed (the API server drops them, often silently),
// so a misspelt field (`readinessprobe`, `limit`) would pass. The package's TypeScript
// declarations list every field of every type: walk the document along them and report any
// field that is not declared.
const modelsDir = path.join(tools, "node_modules", "kubernetes-models");
const interfaces = new Map();  // declaration file → {fields: Map(name → type), imports}
function readInterface(file) {
  if (interfaces.has(file)) return interfaces.get(file);
  const text = fs.readFileSync(file, "utf8");
  const imports = new Map();
  for (const m of text.matchAll(/import \{([^}]*)\} from "([^"]+)";/g)) {
    for (const name of m[1].split(",").map((n) => n.trim()).filter(Boolean)) {
      const [imported, local] = name.split(/\s+as\s+/);
      imports.set((local ?? imported).trim(), m[2]);
    }
  }
  const fields = new Map();
  const body = text.match(/export interface \w+[^{]*\{\n([\s\S]*?)\n\}/);
  // Field lines are indented by 4 spaces; inline map types ({ [name: string]: string }) end
  // with their own closing line and are not walked into.
  for (const m of (body ? body[1] : "").matchAll(/^ {4}"([^"]+)"\??: ([^;\n]+)/gm)) {
    fields.set(m[1], m[2].trim());
  }
  const entry = { fields, imports, dir: path.dirname(file) };
  interfaces.set(file, entry);
  return entry;
}
function declarationFile(from, specifier) {
  if (specifier.startsWith(".")) return path.join(from.dir, specifier.replace(/\.js$/, ".d.ts"));
  if (specifier.startsWith("@kubernetes-models/")) {
    return path.join(tools, "node_modules", `${specifier}.d.ts`);
  }
  return null;  // @kubernetes-models/base types (ModelData, TypeMeta): not walked
}
function checkFields(value, file, where, out) {
  if (value == null || typeof value !== "object") return;
  const decl = readInterface(file);
  if (decl.fields.size === 0) return;  // a scalar-like type (IntOrString, Quantity)
  for (const [key, child] of Object.entries(value)) {
    const type = decl.fields.get(key);
    if (type === undefined) {
      out.push(`${where}/${key}: unknown field (known: ${[...decl.fields.keys()].join(", ")})`);
      continue;
    }
    const element = type.match(/^Array<(\w+)>$/);
    const name = element ? element[1] : type;
    const specifier = decl.imports.get(name);
    const next = specifier && declarationFile(decl, specifier);
    if (!next || !fs.existsSync(next)) continue;
    if (element && Array.isArray(child)) {
      child.forEach((c, i) => checkFields(c, next, `${where}/${key}/${i}`, out));
    } else if (!element) {
      checkFields(child, next, `${where}/${key}`, out);
    }
  }
}

const errors = [];
const documents = [];
for (const name of fs.readdirSync(dir).sort()) {
  if (!/\.ya?ml$/.test(name)) continue;
  const file = path.join(dir, name);
  let docs;
  try {
    docs = yaml.loadAll(fs.readFileSync(file, "utf8"));
  } catch (e) {
    errors.push(`${name}: not YAML: ${e.message}`);
    continue;
  }
  for (const [index, doc] of docs.entries()) {
    if (doc == null) continue;
    const where = `${name} document ${index + 1} (${doc.kind ?? "?"} ${doc.metadata?.name ?? ""})`;
    if (typeof doc.apiVersion !== "string" || typeof doc.kind !== "string") {
      errors.push(`${where}: apiVersion and kind are required`);
      continue;
    }
    documents.push({ file: name, ...doc });
    if (doc.apiVersion.startsWith("kustomize.config.k8s.io/")) {
      // Not an API object: its resources must be files of this folder.
      for (const r of doc.resources ?? []) {
        if (!fs.existsSync(path.join(dir, r))) errors.push(`${where}: resource ${r} not found`);
      }
      continue;
    }
    // apps/v1 Deployment → kubernetes-models/apps/v1/Deployment; v1 Service → .../v1/Service
    const module = path.join(tools, "node_modules", "kubernetes-models", doc.apiVersion,
                             `${doc.kind}.js`);
    let Model;
    try {
      Model = (await import(new URL(`file://${module}`).href))[doc.kind];
    } catch (e) {
      errors.push(`${where}: no schema for ${doc.apiVersion} ${doc.kind} (${e.message})`);
      continue;
    }
    try {
      new Model(doc).validate();
    } catch (e) {
      errors.push(`${where}: ${e.message}`);
    }
    checkFields(doc, module.replace(/\.js$/, ".d.ts"), where, errors);
  }
}
if (errors.length) {
  for (const e of errors) console.error(e);
  process.exit(1);
}
console.log(JSON.stringify(documents));
