"""TLS termination (issue [I] item 6): deploy/nginx/citymesh.conf — the file operators install —
run by a real nginx on loopback with a self-signed certificate in front of a real citymesh-server.
Only the ports, the certificate paths and the upstream address are substituted.

Checks: the certificate verifies and TLS ≥ 1.2 is negotiated, HSTS is sent; plain HTTP only
redirects; a resumable upload with chunks larger than nginx's default 1 MiB body limit goes
through and is verified by the server; an oversized upload still gets the server's own problem
answer; Server-Sent Events are not buffered by the proxy (the first event arrives while the job
is still running)."""
import hashlib
import os
import random
import re
import shutil
import socket
import ssl
import subprocess
import tempfile
import time
import unittest

from harness import Client, Server, SOURCE_DIR, free_port, png_bytes, quote_path

NGINX = shutil.which("nginx") or "/usr/sbin/nginx"


def render_site(text, https_port, http_port, upstream, cert, key):
    """deploy/nginx/citymesh.conf with this test's ports, paths and upstream."""
    out = text.replace("listen 443 ssl http2;", f"listen 127.0.0.1:{https_port} ssl http2;")
    out = out.replace("listen 80;", f"listen 127.0.0.1:{http_port};")
    out = out.replace("server 127.0.0.1:8080;", f"server {upstream};")
    out = out.replace("/etc/citymesh/tls/fullchain.pem", cert)
    out = out.replace("/etc/citymesh/tls/privkey.pem", key)
    for needle in (str(https_port), str(http_port), upstream, cert, key):
        assert needle in out, f"deploy/nginx/citymesh.conf changed: cannot place {needle}"
    return out


def one_image_block(name, sha256=None):
    """A block of one 100 × 100 image, images/a.jpg."""
    image = {"file": "images/a.jpg", "sensor": "cam", "center": [0, 0, 10],
             "center_sigma_m": [0.1, 0.1, 0.1],
             "world_from_cam": [[1, 0, 0], [0, -1, 0], [0, 0, -1]], "rotation_sigma_deg": 1.0}
    if sha256:
        image["sha256"] = sha256
    return {"format": "citymesh-block/1", "name": name, "crs": "LOCAL",
            "sensors": [{"id": "cam", "platform": "aerial", "width": 100, "height": 100,
                         "fx": 100.0, "fy": 100.0, "cx": 50.0, "cy": 50.0, "k1": 0, "k2": 0,
                         "k3": 0, "p1": 0, "p2": 0}],
            "images": [image], "gcps": []}

@unittest.skipUnless(os.path.exists(NGINX), "nginx is not installed (deploy/install-deps.sh "
                     "installs nginx-light)")
class TlsFrontTest(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.dir = tempfile.mkdtemp(prefix="citymesh-tls-")
        os.chmod(cls.dir, 0o755)  # nginx workers may run as another user
        cls.cert = os.path.join(cls.dir, "cert.pem")
        cls.key = os.path.join(cls.dir, "key.pem")
        subprocess.run(["openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "2",
                        "-subj", "/CN=localhost", "-addext",
                        "subjectAltName=DNS:localhost,IP:127.0.0.1",
                        "-keyout", cls.key, "-out", cls.cert],
                       check=True, capture_output=True, timeout=60)
        cls.server = Server(local_workers=1).start()
        upstream = cls.server.url.replace("http://", "").rstrip("/")
        cls.https_port, cls.http_port = free_port(), free_port()
        with open(os.path.join(SOURCE_DIR, "deploy", "nginx", "citymesh.conf")) as f:
            site = render_site(f.read(), cls.https_port, cls.http_port, upstream, cls.cert,
                               cls.key)
        with open(os.path.join(cls.dir, "citymesh.conf"), "w") as f:
            f.write(site)
        temp = {name: os.path.join(cls.dir, name) for name in
                ("client_body", "proxy", "fastcgi", "uwsgi", "scgi")}
        for path in temp.values():
            os.makedirs(path)
            os.chmod(path, 0o777)
        with open(os.path.join(cls.dir, "nginx.conf"), "w") as f:
            f.write(f"""
daemon off;
worker_processes 1;
pid {cls.dir}/nginx.pid;
error_log {cls.dir}/error.log info;
events {{ worker_connections 256; }}
http {{
    access_log {cls.dir}/access.log;
    client_body_temp_path {temp['client_body']};
    proxy_temp_path {temp['proxy']};
    fastcgi_temp_path {temp['fastcgi']};
    uwsgi_temp_path {temp['uwsgi']};
    scgi_temp_path {temp['scgi']};
    include {cls.dir}/citymesh.conf;
}}
""")
        test = subprocess.run([NGINX, "-t", "-p", cls.dir, "-c", f"{cls.dir}/nginx.conf"],
                              capture_output=True, text=True, timeout=30)
        if test.returncode != 0:
            raise RuntimeError("nginx -t refused the configuration:\n" + test.stderr)
        cls.nginx = subprocess.Popen([NGINX, "-p", cls.dir, "-c", f"{cls.dir}/nginx.conf"],
                                     stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        deadline = time.time() + 20
        while time.time() < deadline:
            try:
                socket.create_connection(("127.0.0.1", cls.https_port), timeout=1).close()
                break
            except OSError:
                if cls.nginx.poll() is not None:
                    raise RuntimeError("nginx exited: " + cls.nginx.stderr.read().decode())
                time.sleep(0.05)
        cls.context = ssl.create_default_context(cafile=cls.cert)
        cls.token = cls.server.token("acme")
        cls.url = f"https://localhost:{cls.https_port}"

    @classmethod
    def tearDownClass(cls):
        if getattr(cls, "nginx", None) is not None:
            cls.nginx.terminate()
            try:
                cls.nginx.wait(timeout=10)
            except subprocess.TimeoutExpired:
                cls.nginx.kill()
        cls.server.cleanup()
        shutil.rmtree(cls.dir, ignore_errors=True)

    def client(self):
        return Client(self.url, self.token, ssl_context=self.context)

    def test_certificate_verifies_and_modern_tls_only(self):
        with socket.create_connection(("127.0.0.1", self.https_port), timeout=10) as raw:
            with self.context.wrap_socket(raw, server_hostname="localhost") as tls:
                self.assertIn(tls.version(), ("TLSv1.2", "TLSv1.3"))
        health = self.client().get("/health", record=False)
        self.assertEqual(health.status, 200, health.body)
        self.assertIn("max-age=", health.headers.get("strict-transport-security", ""))
        # A client that does not trust the certificate is refused.
        with self.assertRaises(ssl.SSLError):
            Client(self.url, ssl_context=ssl.create_default_context()).get("/health", record=False)
        # TLS 1.1 and older are refused.
        old = ssl.SSLContext(ssl.PROTOCOL_TLS_CLIENT)
        old.load_verify_locations(self.cert)
        old.minimum_version = ssl.TLSVersion.MINIMUM_SUPPORTED
        old.maximum_version = ssl.TLSVersion.TLSv1_1
        with self.assertRaises((ssl.SSLError, ConnectionError)):
            with socket.create_connection(("127.0.0.1", self.https_port), timeout=10) as raw:
                with old.wrap_socket(raw, server_hostname="localhost"):
                    pass

    def test_plain_http_only_redirects(self):
        plain = Client(f"http://127.0.0.1:{self.http_port}", self.token)
        r = plain.get("/jobs", record=False)
        self.assertEqual(r.status, 301)
        self.assertTrue(r.headers.get("location", "").startswith("https://"), r.headers)
        self.assertNotIn(b"jobs", r.body.replace(b"/jobs", b""))  # nothing of the API answered

    def test_large_chunks_upload_through_the_proxy_and_are_verified(self):
        c = self.client()
        data = os.urandom(5 * 1024 * 1024 + 123)
        manifest = one_image_block("tls", hashlib.sha256(data).hexdigest())
        created = c.post("/v1/datasets", manifest, record=False)
        self.assertEqual(created.status, 201, created.body)
        dataset = created.json()["id"]
        target = f"/v1/datasets/{dataset}/files/{quote_path('images/a.jpg')}"
        chunk = 3 * 1024 * 1024  # > nginx's default client_max_body_size of 1 MiB
        first = c.put(target, body=data[:chunk], record=False,
                      headers={"Content-Type": "application/octet-stream",
                               "Content-Range": f"bytes 0-{chunk - 1}/{len(data)}"})
        self.assertEqual(first.status, 200, first.body)
        head = c.request("HEAD", target, record=False)
        self.assertEqual(int(head.headers["upload-offset"]), chunk)
        rest = c.put(target, body=data[chunk:], record=False,
                     headers={"Content-Type": "application/octet-stream",
                              "Content-Range": f"bytes {chunk}-{len(data) - 1}/{len(data)}"})
        self.assertEqual(rest.status, 200, rest.body)
        committed = c.post(f"/v1/datasets/{dataset}/commit", record=False)
        self.assertEqual(committed.status, 200, committed.body)
        self.assertEqual(committed.json()["status"], "ready")
        # Wrong bytes for the declared sha256 are refused by the server, through the proxy.
        bad = c.post("/v1/datasets", dict(manifest, name="tls-bad"), record=False).json()["id"]
        wrong = c.put(f"/v1/datasets/{bad}/files/{quote_path('images/a.jpg')}",
                      body=b"x" * len(data), record=False,
                      headers={"Content-Type": "application/octet-stream",
                               "Content-Range": f"bytes 0-{len(data) - 1}/{len(data)}"})
        self.assertGreaterEqual(wrong.status, 400, wrong.body)
        self.assertLess(wrong.status, 500, wrong.body)
        self.assertIn("problem+json", wrong.headers.get("content-type", ""))

    def test_server_sent_events_are_not_buffered(self):
        c = self.client()
        created = c.post("/v1/datasets", one_image_block("tls-sse"), record=False)
        dataset = created.json()["id"]
        target = f"/v1/datasets/{dataset}/files/{quote_path('images/a.jpg')}"
        image = png_bytes(100, 100, random.Random(3))
        c.put(target, body=image, record=False,
              headers={"Content-Type": "application/octet-stream",
                       "Content-Range": f"bytes 0-{len(image) - 1}/{len(image)}"})
        self.assertEqual(c.post(f"/v1/datasets/{dataset}/commit", record=False).status, 200)
        # A job that sleeps far longer than the socket timeout below; cancelled at the end.
        job = c.post("/processes/reconstruct/execution",
                     {"dataset": dataset, "options": {"stages": ["validate", "testing_sleep"],
                                                      "testing": {"seconds": 300}}},
                     record=False).json()["jobID"]
        try:
            # Once the job sits in testing_sleep, nothing ends the event stream for minutes: a
            # buffering proxy would hold the first event and the read below would time out.
            deadline = time.time() + 120
            while time.time() < deadline:
                stages = {st["name"]: st["status"]
                          for st in c.get(f"/jobs/{job}", record=False).json()["stages"]}
                if stages.get("testing_sleep") == "running":
                    break
                self.assertNotIn("failed", stages.values(), stages)
                time.sleep(0.2)
            self.assertEqual(stages.get("testing_sleep"), "running", stages)
            with socket.create_connection(("127.0.0.1", self.https_port), timeout=30) as raw:
                with self.context.wrap_socket(raw, server_hostname="localhost") as tls:
                    tls.sendall((f"GET /jobs/{job}/events HTTP/1.1\r\nHost: localhost\r\n"
                                 f"Authorization: Bearer {self.token}\r\n"
                                 "Accept: text/event-stream\r\n\r\n").encode())
                    received = b""
                    while b"\ndata:" not in received and b"\r\ndata:" not in received:
                        piece = tls.recv(65536)
                        if not piece:
                            break
                        received += piece
            self.assertRegex(received.split(b"\r\n", 1)[0].decode(), r"HTTP/1\.1 200")
            self.assertIn(b"text/event-stream", received)
            self.assertRegex(received.decode("utf-8", "replace"), re.compile(r"\ndata:"))
            # The event came through while the job still runs: nginx passed it on at once
            # instead of holding it until the stream ended.
            self.assertEqual(c.get(f"/jobs/{job}", record=False).json()["status"], "running")
        finally:
            c.delete(f"/jobs/{job}", record=False)


if __name__ == "__main__":
    unittest.main()
