"""Isolation (issue [I] item 4): every operation of api/openapi.yaml × every wrong credential.

For each operation the spec lists, with its path filled from real resources of tenant acme:
  - no token, a malformed token and an unknown token → 401;
  - a worker token on a user endpoint, and a user token on a worker endpoint → 403;
  - tenant globex's user token on acme's resource → 404, answered exactly as for an id that does
    not exist (same status, same problem type), so a tenant cannot even learn that the id exists;
    on collections (GET /v1/datasets, GET /jobs) globex sees none of acme's ids.
Every refusal is problem+json. Afterwards acme's dataset, job and running task are untouched.
The operation list comes from the spec, so a new endpoint is covered the day it is specified.

Slow clients (slowloris): hundreds of connections that dribble their headers are closed after the
header timeout and never delay other clients."""
import json
import os
import socket
import subprocess
import time
import unittest
import urllib.parse

from harness import SOURCE_DIR, Client, Server, make_block, upload_file

# The operations anyone may call: health and metrics for monitoring, the OGC API landing page and
# conformance and the OpenAPI document for SDI tooling, and the web console's static files (a
# browser loads them before the user has signed in). Every other operation needs a token.
PUBLIC = {("GET", "/health"), ("OPTIONS", "/health"), ("GET", "/metrics"), ("GET", "/"),
          ("GET", "/conformance"), ("GET", "/api"), ("GET", "/console/{file}")}


def spec_operations():
    """[(METHOD, path template, security names)] of api/openapi.yaml, via the js-yaml the tools
    already install."""
    script = (
        "const yaml = require(process.argv[1]);"
        "const spec = yaml.load(require('fs').readFileSync(process.argv[2], 'utf8'));"
        "const out = [];"
        "for (const [p, item] of Object.entries(spec.paths))"
        "  for (const m of ['get','put','post','delete','head','options','patch'])"
        "    if (item[m]) out.push([m.toUpperCase(), p,"
        "      (item[m].security ?? spec.security ?? []).flatMap(s => Object.keys(s))]);"
        "console.log(JSON.stringify(out));")
    run = subprocess.run(["node", "-e", script, "--",
                          os.path.join(SOURCE_DIR, "tools", "node_modules", "js-yaml"),
                          os.path.join(SOURCE_DIR, "api", "openapi.yaml")],
                         capture_output=True, text=True, timeout=60)
    if run.returncode != 0:
        raise AssertionError(f"cannot read api/openapi.yaml: {run.stderr}")
    return json.loads(run.stdout)


class IsolationTest(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.server = Server(extra_args=["--enable-test-stages"]).start()
        cls.user = cls.server.token("acme")
        cls.other = cls.server.token("globex")
        cls.worker = cls.server.token("acme", worker=True)
        manifest, files = make_block(None, n_images=6, width=64, height=48)
        c = Client(cls.server.url, cls.user)
        cls.dataset = c.post("/v1/datasets", body=manifest).json()["id"]
        for rel, data in files.items():
            upload_file(c, cls.dataset, rel, data)
        assert c.post(f"/v1/datasets/{cls.dataset}/commit").status == 200
        cls.image = sorted(files)[1]
        r = c.post("/processes/reconstruct/execution",
                   body={"dataset": cls.dataset, "options": {"stages": ["validate"]}})
        assert r.status == 201, r
        cls.job = r.json()["jobID"]
        # The validate task stays leased (running) through the test; nobody else may touch it.
        w = Client(cls.server.url, cls.worker)
        r = w.post("/v1/worker/lease", body={"worker": "isolation:1"})
        assert r.status == 200, r
        cls.task = r.json()["task"]
        w.close()
        c.close()

    @classmethod
    def tearDownClass(cls):
        cls.server.cleanup()

    def fill(self, template, real=True):
        values = {"{datasetId}": self.dataset if real else "ds_00000000000000000000",
                  "{jobId}": self.job if real else "job_00000000000000000000",
                  "{taskId}": self.task["id"] if real else "task_00000000000000000000",
                  "{processId}": "reconstruct", "{path}": self.image,
                  "{comparisonId}": "cmp_00000000000000000000",
                  "{name}": "block.json" if "/worker/" in template else "validate.json"}
        for key, value in values.items():
            template = template.replace(key, value)
        return template

    def call(self, token, method, path):
        c = Client(self.server.url, token)
        body = None
        headers = {}
        if method in ("POST", "PUT"):
            body = b"{}"
            headers["Content-Type"] = "application/json"
            if "/outputs/" in path:
                headers["X-Lease-Id"] = self.task["lease_id"]
        try:
            return c.request(method, path, body=body, headers=headers, record=False)
        finally:
            c.close()

    def assert_problem(self, r, status, what):
        self.assertEqual(r.status, status, f"{what}: {r.status} {r.body[:300]!r}")
        if r.body:  # HEAD has no body
            self.assertEqual(r.headers.get("content-type"), "application/problem+json", what)
            self.assertEqual(r.json()["status"], status, what)

    def test_every_operation_refuses_every_wrong_credential(self):
        operations = spec_operations()
        self.assertGreaterEqual(len(operations), 25)
        checked = 0
        for method, template, security in operations:
            if (method, template) in PUBLIC:
                self.assertEqual(security, [], f"{method} {template} should be public")
                continue
            worker_endpoint = "workerToken" in security
            path = self.fill(template)
            what = f"{method} {template}"
            for token, label in ((None, "no token"), ("not-a-token", "malformed token"),
                                 ("0" * 64, "unknown token")):
                self.assert_problem(self.call(token, method, path), 401, f"{what}, {label}")
            wrong_kind = self.user if worker_endpoint else self.worker
            self.assert_problem(self.call(wrong_kind, method, path), 403,
                                f"{what}, {'user' if worker_endpoint else 'worker'} token")
            checked += 1
            if worker_endpoint or "{" not in template or template.startswith("/processes"):
                continue
            # Another tenant: an existing id answers exactly like an id that does not exist.
            theirs = self.call(self.other, method, path)
            nobody = self.call(self.other, method, self.fill(template, real=False))
            self.assert_problem(theirs, 404, f"{what}, other tenant")
            self.assertEqual(theirs.status, nobody.status, what)
            if theirs.body:
                self.assertEqual(theirs.json()["type"], nobody.json()["type"], what)
        self.assertGreaterEqual(checked, 20)

        # Collections show a tenant only its own items.
        other = Client(self.server.url, self.other)
        listed = json.dumps(other.get("/v1/datasets").json()) + json.dumps(other.get("/jobs").json())
        self.assertNotIn(self.dataset, listed)
        self.assertNotIn(self.job, listed)
        other.close()

        # Nothing of acme's changed: the dataset is ready, the job runs, the lease holds.
        c = Client(self.server.url, self.user)
        self.assertEqual(c.get(f"/v1/datasets/{self.dataset}").json()["status"], "ready")
        self.assertEqual(c.get(f"/jobs/{self.job}").json()["status"], "running")
        c.close()
        w = Client(self.server.url, self.worker)
        r = w.post(f"/v1/worker/tasks/{self.task['id']}/heartbeat",
                   body={"lease_id": self.task["lease_id"], "progress": 0.5})
        self.assertEqual(r.status, 200, r)
        w.close()


class SlowClientTest(unittest.TestCase):
    SLOW = 300
    HEADER_TIMEOUT_S = 2

    def setUp(self):
        self.server = Server(
            config={"limits": {"header_timeout_seconds": self.HEADER_TIMEOUT_S}}).start()

    def tearDown(self):
        self.server.cleanup()

    def test_dribbling_headers_are_cut_off_and_do_not_delay_others(self):
        url = urllib.parse.urlparse(self.server.url)
        host, port = url.hostname, url.port
        slow = []
        for _ in range(self.SLOW):
            s = socket.create_connection((host, port), timeout=5)
            s.sendall(b"GET /health HTTP/1.1\r\nHost: x\r\n")
            slow.append(s)
        started = time.time()
        worst = 0.0
        c = Client(self.server.url)
        while time.time() - started < self.HEADER_TIMEOUT_S + 2:
            for s in slow:  # one more header line each, never the blank line that ends them
                try:
                    s.sendall(b"X-Slow: 1\r\n")
                except OSError:
                    pass
            t = time.time()
            r = c.get("/health", record=False)
            worst = max(worst, time.time() - t)
            self.assertEqual(r.status, 200)
            time.sleep(0.25)
        c.close()
        self.assertLess(worst, 1.0, "a normal request waited behind the slow clients")
        # Every slow connection has been closed by the server by now.
        still_open = 0
        for s in slow:
            s.settimeout(0.5)
            try:
                if s.recv(1024):
                    still_open += 1  # answered instead of cut off: also not held open
                    continue
            except socket.timeout:
                still_open += 1
            except OSError:
                pass
            finally:
                s.close()
        self.assertEqual(still_open, 0, f"{still_open} of {self.SLOW} slow connections still open")


if __name__ == "__main__":
    unittest.main()
