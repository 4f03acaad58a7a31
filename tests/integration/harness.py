"""Cross-process test harness: real citymesh-server and citymesh-worker processes, a real SQLite
file in a temporary data directory, real HTTP over 127.0.0.1.

Only the Python standard library is used, so the tests run on a bare Debian 12 with python3.
Every JSON response the tests see is recorded (RECORDER) and checked against api/openapi.yaml at
the end of each test module by tools/validate-responses.mjs, so the spec and the server cannot
drift apart.
"""
import hashlib
import http.client
import json
import os
import random
import shutil
import signal
import socket
import sqlite3
import struct
import subprocess
import tempfile
import threading
import time
import unittest
import urllib.parse
import zlib

BIN_DIR = os.environ.get("CITYMESH_BIN_DIR", os.path.join(os.getcwd(), "bin"))
SOURCE_DIR = os.environ.get(
    "CITYMESH_SOURCE_DIR", os.path.abspath(os.path.join(os.path.dirname(__file__), "..", "..")))


def binary(name):
    path = os.path.join(BIN_DIR, name)
    if not os.path.exists(path):
        raise unittest.SkipTest(f"{path} not built")
    return path


def sha256_bytes(data):
    return hashlib.sha256(data).hexdigest()


def sha256_file(path):
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


# ---------------------------------------------------------------------------------------------
# Recording responses for the OpenAPI check.

class Recorder:
    def __init__(self):
        self.lock = threading.Lock()
        self.lines = []

    def record(self, method, path, status, content_type, body):
        if not content_type or "json" not in content_type:
            return
        try:
            parsed = json.loads(body) if body else None
        except ValueError:
            parsed = {"__not_json__": body[:200].decode("utf-8", "replace")}
        with self.lock:
            self.lines.append({"method": method, "path": path, "status": status,
                               "content_type": content_type.split(";")[0].strip(),
                               "body": parsed})

    def check_against_spec(self, testcase):
        """Validates every recorded body against the response schemas of api/openapi.yaml."""
        script = os.path.join(SOURCE_DIR, "tools", "validate-responses.mjs")
        spec = os.path.join(SOURCE_DIR, "api", "openapi.yaml")
        if not os.path.exists(os.path.join(SOURCE_DIR, "tools", "node_modules")):
            testcase.fail("tools/node_modules missing: run deploy/install-deps.sh")
        with tempfile.NamedTemporaryFile("w", suffix=".jsonl", delete=False) as f:
            for line in self.lines:
                f.write(json.dumps(line) + "\n")
            recorded = f.name
        try:
            run = subprocess.run(["node", script, spec, recorded], capture_output=True, text=True,
                                 timeout=120)
            testcase.assertEqual(run.returncode, 0,
                                 f"responses do not match api/openapi.yaml:\n{run.stdout}\n{run.stderr}")
        finally:
            os.unlink(recorded)


RECORDER = Recorder()


# ---------------------------------------------------------------------------------------------
# HTTP client with a keep-alive connection per instance.

class Response:
    def __init__(self, status, headers, body):
        self.status = status
        self.headers = {k.lower(): v for k, v in headers}
        self.body = body

    def json(self):
        return json.loads(self.body)

    def __repr__(self):
        return f"<{self.status} {self.body[:300]!r}>"


class Client:
    def __init__(self, url, token=None, timeout=30, ssl_context=None):
        """`url` http://... or https://... (then `ssl_context` verifies the server)."""
        parts = urllib.parse.urlparse(url)
        self.host, self.port = parts.hostname, parts.port
        self.https = parts.scheme == "https"
        self.ssl_context = ssl_context
        self.token = token
        self.timeout = timeout
        self.conn = None

    def _connection(self):
        if self.conn is None:
            if self.https:
                self.conn = http.client.HTTPSConnection(self.host, self.port, timeout=self.timeout,
                                                        context=self.ssl_context)
            else:
                self.conn = http.client.HTTPConnection(self.host, self.port, timeout=self.timeout)
        return self.conn

    def close(self):
        if self.conn:
            self.conn.close()
            self.conn = None

    def request(self, method, path, body=None, headers=None, record=True, retries=1):
        hdrs = {}
        if self.token:
            hdrs["Authorization"] = f"Bearer {self.token}"
        if isinstance(body, (dict, list)):
            body = json.dumps(body).encode()
            hdrs["Content-Type"] = "application/json"
        if headers:
            hdrs.update(headers)
        for attempt in range(retries + 1):
            try:
                conn = self._connection()
                conn.request(method, path, body=body, headers=hdrs)
                r = conn.getresponse()
                data = r.read()
                resp = Response(r.status, r.getheaders(), data)
                if resp.headers.get("connection", "").lower() == "close":
                    self.close()
                break
            except (ConnectionError, http.client.HTTPException, socket.timeout, OSError):
                self.close()
                if attempt == retries:
                    raise
                time.sleep(0.2)
        if record and method != "HEAD":
            RECORDER.record(method, path, resp.status, resp.headers.get("content-type"), data)
        return resp

    def get(self, path, **kw):
        return self.request("GET", path, **kw)

    def post(self, path, body=None, **kw):
        return self.request("POST", path, body=body, **kw)

    def put(self, path, body=None, **kw):
        return self.request("PUT", path, body=body, **kw)

    def delete(self, path, **kw):
        return self.request("DELETE", path, **kw)


def quote_path(path):
    return urllib.parse.quote(path, safe="/")


# ---------------------------------------------------------------------------------------------
# Processes.

def stop_process(proc):
    """SIGTERM, then SIGKILL if the process has not ended within 15 s."""
    if proc and proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


class Server:
    """A citymesh-server on 127.0.0.1 with its own data directory."""

    def __init__(self, data_dir=None, extra_args=(), local_workers=0, port=0, config=None):
        self.data_dir = data_dir or tempfile.mkdtemp(prefix="citymesh-it-")
        self.port = port
        self.config_path = None
        if config is not None:
            path = os.path.join(self.data_dir, "..", os.path.basename(self.data_dir) + ".config.json")
            self.config_path = path
            with open(path, "w") as f:
                json.dump(config, f)
            extra_args = list(extra_args) + ["--config", path]
        self.extra_args = list(extra_args)
        self.local_workers = local_workers
        self.proc = None
        self.url = None
        self.log_path = os.path.join(self.data_dir, "..", os.path.basename(self.data_dir) + ".server.log")

    def token(self, tenant, worker=False):
        cmd = [binary("citymesh-server"), "token", "create", "--data", self.data_dir,
               "--tenant", tenant]
        if worker:
            cmd.append("--worker")
        out = subprocess.run(cmd, capture_output=True, text=True, timeout=30)
        if out.returncode != 0:
            raise RuntimeError(f"token create failed: {out.stderr}")
        return out.stdout.strip()

    def start(self, timeout=30):
        info = os.path.join(self.data_dir, "server.json")
        if os.path.exists(info):
            os.unlink(info)
        with open(self.log_path, "ab") as log:
            self.proc = subprocess.Popen(
                [binary("citymesh-server"), "--data", self.data_dir, "--listen", f"127.0.0.1:{self.port}",
                 "--local-workers", str(self.local_workers), "--enable-test-stages"]
                + self.extra_args, stdout=log, stderr=log)
        deadline = time.time() + timeout
        while time.time() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"server exited with {self.proc.returncode}; log:\n{self.log()}")
            try:
                with open(info) as f:
                    self.url = json.load(f)["url"]
                c = Client(self.url)
                if c.get("/health", record=False).status == 200:
                    c.close()
                    return self
            except (OSError, ValueError, KeyError, ConnectionError):
                pass
            time.sleep(0.05)
        raise RuntimeError("server did not come up")

    def log(self):
        try:
            with open(self.log_path, "rb") as f:
                return f.read()[-4000:].decode("utf-8", "replace")
        except OSError:
            return ""

    def kill9(self):
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait()

    def stop(self):
        stop_process(self.proc)

    def db_path(self):
        for name in ("citymesh.db", "citymesh.sqlite", "store.db"):
            p = os.path.join(self.data_dir, name)
            if os.path.exists(p):
                return p
        for name in os.listdir(self.data_dir):
            if name.endswith((".db", ".sqlite", ".sqlite3")):
                return os.path.join(self.data_dir, name)
        raise FileNotFoundError("no SQLite database in the data directory")

    def tool(self, *args):
        """Runs `citymesh-server ARGS...` (fsck, backup, restore): (exit code, JSON stdout or
        None, stderr)."""
        proc = subprocess.run([binary("citymesh-server"), *args], capture_output=True, text=True,
                              timeout=300)
        try:
            out = json.loads(proc.stdout) if proc.stdout.strip() else None
        except ValueError:
            out = None
        return proc.returncode, out, proc.stderr

    def integrity_check(self):
        con = sqlite3.connect(self.db_path())
        try:
            return con.execute("PRAGMA integrity_check").fetchone()[0]
        finally:
            con.close()

    def cleanup(self):
        self.stop()
        shutil.rmtree(self.data_dir, ignore_errors=True)
        for path in (self.log_path, self.config_path):
            try:
                if path:
                    os.unlink(path)
            except OSError:
                pass


def free_port():
    """A port that was free a moment ago, for tests that restart a server on the same address."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Worker:
    def __init__(self, server_url, token, slots=1, extra_args=()):
        self.log_path = tempfile.mktemp(prefix="citymesh-worker-", suffix=".log")
        with open(self.log_path, "ab") as log:
            self.proc = subprocess.Popen(
                [binary("citymesh-worker"), "--server", server_url, "--token", token,
                 "--slots", str(slots), "--enable-test-stages"] + list(extra_args),
                stdout=log, stderr=log)

    def kill9(self):
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGKILL)
            self.proc.wait()

    def stop(self):
        stop_process(self.proc)

    def log(self):
        try:
            with open(self.log_path, "rb") as f:
                return f.read()[-3000:].decode("utf-8", "replace")
        except OSError:
            return ""


# ---------------------------------------------------------------------------------------------
# Test blocks: real image files (PNG written here), a manifest per DESIGN.md §4.

def png_bytes(width, height, rng, channels=3):
    """An uncompressible noisy PNG of the given size (so uploads move real bytes)."""
    color_type = {1: 0, 3: 2}[channels]
    raw = bytearray()
    row_len = width * channels
    for _ in range(height):
        raw.append(0)
        raw.extend(rng.randbytes(row_len))
    def chunk(kind, data):
        c = struct.pack(">I", len(data)) + kind + data
        return c + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)
    ihdr = struct.pack(">IIBBBBB", width, height, 8, color_type, 0, 0, 0)
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(bytes(raw), 1))
            + chunk(b"IEND", b""))


def mask_png(width, height):
    raw = bytearray()
    for y in range(height):
        raw.append(0)
        raw.extend(b"\xff" * width if y < height * 0.8 else b"\x00" * width)
    def chunk(kind, data):
        c = struct.pack(">I", len(data)) + kind + data
        return c + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(bytes(raw)))
            + chunk(b"IEND", b""))


def make_block(root, n_images=48, width=320, height=240, seed=7, with_sha=True):
    """Writes a block folder with n_images PNG images over two platforms, one mask and two GCPs.
    Returns (manifest dict, {relative path: bytes}) for every file except block.json."""
    rng = random.Random(seed)
    files = {}
    files["masks/mms-front.png"] = mask_png(width, height)
    sensors = [
        {"id": "uav-nadir", "platform": "aerial", "rig": "uav", "width": width, "height": height,
         "fx": 300.0, "fy": 300.0, "cx": width / 2, "cy": height / 2,
         "k1": 0.0, "k2": 0.0, "k3": 0.0, "p1": 0.0, "p2": 0.0, "mask": None},
        {"id": "mms-front", "platform": "mms", "rig": "car", "width": width, "height": height,
         "fx": 250.0, "fy": 250.0, "cx": width / 2, "cy": height / 2,
         "k1": 0.0, "k2": 0.0, "k3": 0.0, "p1": 0.0, "p2": 0.0, "mask": "masks/mms-front.png"},
    ]
    images = []
    for i in range(n_images):
        aerial = i % 3 == 0
        name = f"images/{'uav' if aerial else 'mms'}/{i:04d}.png"
        data = png_bytes(width, height, rng)
        files[name] = data
        img = {"file": name, "sensor": "uav-nadir" if aerial else "mms-front",
               "time": f"2019-03-01T10:{i // 60:02d}:{i % 60:02d}.000Z",
               "center": [840000.0 + i, 820000.0 + (0 if aerial else 5.0), 120.0 if aerial else 2.5],
               "center_sigma_m": [0.05, 0.05, 0.08] if aerial else [1.0, 1.0, 1.5],
               "world_from_cam": [[1, 0, 0], [0, -1, 0], [0, 0, -1]] if aerial
                                 else [[1, 0, 0], [0, 0, 1], [0, -1, 0]],
               "rotation_sigma_deg": 0.01 if aerial else 0.5, "mask": None}
        if with_sha:
            img["sha256"] = sha256_bytes(data)
        images.append(img)
    manifest = {
        "format": "citymesh-block/1", "name": "it-block", "crs": "EPSG:2326",
        "sensors": sensors, "images": images,
        "gcps": [
            {"id": "GCP01", "role": "control", "xyz": [840010.0, 820010.0, 5.0],
             "sigma_m": [0.01, 0.01, 0.01],
             "observations": [{"image": images[0]["file"], "u": 0.30 * width, "v": 0.33 * height},
                              {"image": images[3]["file"], "u": 0.37 * width, "v": 0.34 * height}]},
            {"id": "CHK01", "role": "check", "xyz": [840012.0, 820011.0, 5.1],
             "sigma_m": [0.01, 0.01, 0.01],
             "observations": [{"image": images[0]["file"], "u": 0.62 * width, "v": 0.37 * height},
                              {"image": images[3]["file"], "u": 0.65 * width, "v": 0.38 * height}]},
        ],
        "regions": [{"name": "facade", "min": [839990.0, 819990.0, 0.0],
                     "max": [840060.0, 820010.0, 30.0]}],
    }
    if root:
        os.makedirs(root, exist_ok=True)
        for rel, data in files.items():
            p = os.path.join(root, rel)
            os.makedirs(os.path.dirname(p), exist_ok=True)
            with open(p, "wb") as f:
                f.write(data)
        with open(os.path.join(root, "block.json"), "w") as f:
            json.dump(manifest, f, indent=1)
    return manifest, files


def committed_dataset(client, manifest, files, chunk=64 * 1024, record=True):
    """Creates a dataset from manifest, uploads files ({rel: bytes}) and commits it; returns its
    id. Raises RuntimeError naming the step that the server refused."""
    created = client.post("/v1/datasets", body=manifest, record=record)
    if created.status != 201:
        raise RuntimeError(f"create dataset: {created}")
    ds = created.json()["id"]
    for rel, data in files.items():
        upload_file(client, ds, rel, data, chunk=chunk)
    committed = client.post(f"/v1/datasets/{ds}/commit", record=record)
    if committed.status != 200:
        raise RuntimeError(f"commit: {committed}")
    return ds


def upload_file(client, dataset_id, rel, data, chunk=64 * 1024, resend_one=False):
    """Uploads data in Content-Range chunks, resuming from HEAD's Upload-Offset."""
    target = f"/v1/datasets/{dataset_id}/files/{quote_path(rel)}"
    head = client.request("HEAD", target)
    offset = int(head.headers.get("upload-offset", "0")) if head.status == 200 else 0
    total = len(data)
    sent_twice = False
    last = None
    while offset < total or total == 0:
        end = min(offset + chunk, total)
        body = data[offset:end]
        hdrs = {"Content-Type": "application/octet-stream",
                "Content-Range": f"bytes {offset}-{end - 1}/{total}"}
        last = client.put(target, body=body, headers=hdrs)
        if last.status >= 300:
            raise AssertionError(f"upload of {rel} at {offset}: {last}")
        if resend_one and not sent_twice and end < total:
            again = client.put(target, body=body, headers=hdrs)  # the same chunk a second time
            if again.status >= 300:
                raise AssertionError(f"resent chunk of {rel} refused: {again}")
            sent_twice = True
        offset = end
        if total == 0:
            break
    return last


def open_partial_chunk(url, token, dataset_id, rel, data, start, length):
    """Sends a chunk's headers and only half of its body; returns the open socket."""
    parts = urllib.parse.urlparse(url)
    s = socket.create_connection((parts.hostname, parts.port), timeout=10)
    end = min(start + length, len(data))
    head = (f"PUT /v1/datasets/{dataset_id}/files/{quote_path(rel)} HTTP/1.1\r\n"
            f"Host: {parts.hostname}:{parts.port}\r\nAuthorization: Bearer {token}\r\n"
            f"Content-Type: application/octet-stream\r\n"
            f"Content-Range: bytes {start}-{end - 1}/{len(data)}\r\n"
            f"Content-Length: {end - start}\r\n\r\n").encode()
    s.sendall(head + data[start:start + (end - start) // 2])
    return s


def cut_upload_mid_chunk(url, token, dataset_id, rel, data, start, length):
    """Sends a chunk's headers and only part of its body, then drops the connection."""
    s = open_partial_chunk(url, token, dataset_id, rel, data, start, length)
    time.sleep(0.1)
    s.close()


def wait_job(client, job_id, timeout=120, until=("successful", "failed", "dismissed")):
    deadline = time.time() + timeout
    last = None
    while time.time() < deadline:
        r = client.get(f"/jobs/{job_id}", retries=3)
        if r.status == 200:
            last = r.json()
            if last["status"] in until:
                return last
        time.sleep(0.2)
    raise AssertionError(f"job {job_id} did not reach {until}: {last}")


def read_sse(url, token, path, stop_when, timeout=60):
    """Reads a Server-Sent Events stream; returns the list of (event, data) until stop_when."""
    parts = urllib.parse.urlparse(url)
    conn = http.client.HTTPConnection(parts.hostname, parts.port, timeout=timeout)
    conn.request("GET", path, headers={"Authorization": f"Bearer {token}",
                                        "Accept": "text/event-stream"})
    r = conn.getresponse()
    if r.status != 200:
        raise AssertionError(f"SSE {path}: {r.status} {r.read()[:300]!r}")
    events = []
    event, data = "message", []
    deadline = time.time() + timeout
    while time.time() < deadline:
        line = r.fp.readline()
        if not line:
            break
        line = line.decode().rstrip("\r\n")
        if line == "":
            if data:
                events.append((event, "\n".join(data)))
                if stop_when(event, "\n".join(data)):
                    break
            event, data = "message", []
        elif line.startswith(":"):
            continue
        elif line.startswith("event:"):
            event = line[6:].strip()
        elif line.startswith("data:"):
            data.append(line[5:].lstrip())
    conn.close()
    return events
