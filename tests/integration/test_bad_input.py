"""Bad-input table: each case answers 4xx application/problem+json naming the fault; nothing
outside the data directory is touched; the server keeps serving; earlier data stay intact."""
import copy
import io
import json
import os
import shutil
import socket
import tarfile
import tempfile
import unittest
import urllib.parse
import zipfile

from harness import (RECORDER, Client, Server, make_block, sha256_bytes, upload_file)


def tar_bytes(entries):
    """entries: list of (TarInfo-modifier, name, data)."""
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w") as t:
        for kind, name, data in entries:
            info = tarfile.TarInfo(name)
            if kind == "file":
                info.size = len(data)
                t.addfile(info, io.BytesIO(data))
            elif kind == "symlink":
                info.type = tarfile.SYMTYPE
                info.linkname = data
                t.addfile(info)
            elif kind == "hardlink":
                info.type = tarfile.LNKTYPE
                info.linkname = data
                t.addfile(info)
            elif kind == "chardev":
                info.type = tarfile.CHRTYPE
                info.devmajor, info.devminor = 1, 3
                t.addfile(info)
    return buf.getvalue()


def zip_bytes(entries):
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        for name, data in entries:
            z.writestr(zipfile.ZipInfo(name), data)
    return buf.getvalue()


def raw_request(url, request_bytes, body=b""):
    """Sends bytes exactly as given (for targets a normal client would normalise). A server may
    answer and close before it has read the whole body (413): then the rest is not sent."""
    parts = urllib.parse.urlparse(url)
    with socket.create_connection((parts.hostname, parts.port), timeout=10) as s:
        s.sendall(request_bytes)
        try:
            s.sendall(body)
        except (BrokenPipeError, ConnectionResetError):
            pass
        data = b""
        while True:
            try:
                chunk = s.recv(65536)
            except ConnectionResetError:
                break
            if not chunk:
                break
            data += chunk
            if b"\r\n\r\n" in data:
                head, rest = data.split(b"\r\n\r\n", 1)
                length = [int(line.split(b":")[1]) for line in head.split(b"\r\n")
                          if line.lower().startswith(b"content-length:")]
                if length and len(rest) >= length[0]:
                    break
        head, _, rest = data.partition(b"\r\n\r\n")
        head = head.decode("latin-1")
        status = int(head.split(" ", 2)[1])
        return status, head, rest


class RawResponse:
    """Adapts a raw answer to the Response interface used by check_problem."""

    def __init__(self, status, head, body):
        self.status = status
        self.headers = {}
        for line in head.split("\r\n")[1:]:
            k, _, v = line.partition(":")
            self.headers[k.strip().lower()] = v.strip()
        self.body = body

    def __repr__(self):
        return f"<{self.status} {self.body[:300]!r}>"


def oversize_post(url, token, path, size):
    head = (f"POST {path} HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer {token}\r\n"
            f"Content-Type: application/json\r\nContent-Length: {size}\r\n\r\n").encode()
    return RawResponse(*raw_request(url, head, b"{\"pad\": \"" + b"x" * (size - 11) + b"\"}"))


class BadInputTest(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.sandbox = tempfile.mkdtemp(prefix="citymesh-bad-")
        cls.data_dir = os.path.join(cls.sandbox, "data")
        os.makedirs(cls.data_dir)
        cls.server = Server(data_dir=cls.data_dir,
                            config={"limits": {"max_body_bytes": 1 << 20}}).start()
        cls.user = cls.server.token("acme")
        cls.other = cls.server.token("globex")
        cls.worker = cls.server.token("acme", worker=True)
        cls.manifest, cls.files = make_block(None, n_images=6, width=64, height=48)
        c = Client(cls.server.url, cls.user)
        # Earlier data: a complete, committed dataset that no bad request may damage.
        r = c.post("/v1/datasets", body=cls.manifest)
        assert r.status == 201, r
        cls.good = r.json()["id"]
        for rel, data in cls.files.items():
            upload_file(c, cls.good, rel, data)
        assert c.post(f"/v1/datasets/{cls.good}/commit").status == 200
        # An open dataset to aim uploads at.
        cls.open_ds = c.post("/v1/datasets", body=cls.manifest).json()["id"]
        c.close()
        cls.before = sorted(os.listdir(cls.sandbox))

    @classmethod
    def tearDownClass(cls):
        cls.server.cleanup()
        shutil.rmtree(cls.sandbox, ignore_errors=True)

    def manifest_with(self, mutate):
        m = copy.deepcopy(self.manifest)
        mutate(m)
        return m

    def cases(self):
        """(name, callable returning (status, content_type, body), allowed statuses, field hint)."""
        u = Client(self.server.url, self.user)
        other = Client(self.server.url, self.other)
        w = Client(self.server.url, self.worker)
        anon = Client(self.server.url)
        bad = Client(self.server.url, "cmu_not_a_real_token")
        ds, good = self.open_ds, self.good
        img0 = self.manifest["images"][0]["file"]

        def post_manifest(m):
            return u.post("/v1/datasets", body=m)

        def set_(path, value):
            def mutate(m):
                obj = m
                for k in path[:-1]:
                    obj = obj[k]
                obj[path[-1]] = value
            return mutate

        big_rotation = [[1.2, 0, 0], [0, 1, 0], [0, 0, 1]]
        return [
            ("malformed JSON", lambda: u.post("/v1/datasets", body=b"{\"format\": ",
                                              headers={"Content-Type": "application/json"}),
             {400}, None),
            ("JSON array instead of object", lambda: u.post("/v1/datasets", body=[1, 2]),
             {400, 422}, None),
            ("missing sensors", lambda: post_manifest(self.manifest_with(
                lambda m: m.pop("sensors"))), {400, 422}, "sensors"),
            ("wrong format", lambda: post_manifest(self.manifest_with(
                set_(["format"], "colmap"))), {400, 422}, "/format"),
            ("unknown sensor", lambda: post_manifest(self.manifest_with(
                set_(["images", 0, "sensor"], "mms-9"))), {400, 422}, "/images/0/sensor"),
            ("duplicate image", lambda: post_manifest(self.manifest_with(
                lambda m: m["images"].append(copy.deepcopy(m["images"][0])))), {400, 422},
             "/images/6"),
            ("NaN literal in pose", lambda: u.post(
                "/v1/datasets", body=json.dumps(self.manifest).replace(
                    "840000.0", "NaN", 1).encode(), headers={"Content-Type": "application/json"}),
             {400, 422}, None),
            # valijson aborted the process on a "format" applied to an array (fuzzer finding).
            ("capture time as an array", lambda: post_manifest(self.manifest_with(
                set_(["images", 0, "time"], [1]))), {400}, "/images/0/time"),
            ("pose as a string", lambda: post_manifest(self.manifest_with(
                set_(["images", 0, "center", 0], "NaN"))), {400, 422}, "/images/0/center"),
            ("rotation not orthonormal", lambda: post_manifest(self.manifest_with(
                set_(["images", 1, "world_from_cam"], big_rotation))), {400, 422},
             "/images/1/world_from_cam"),
            ("negative sigma", lambda: post_manifest(self.manifest_with(
                set_(["images", 0, "center_sigma_m", 0], -1.0))), {400, 422},
             "/images/0/center_sigma_m"),
            ("observation of unknown image", lambda: post_manifest(self.manifest_with(
                set_(["gcps", 0, "observations", 0, "image"], "images/none.png"))), {400, 422},
             "/gcps/0/observations/0/image"),
            ("path traversal in manifest", lambda: post_manifest(self.manifest_with(
                set_(["images", 0, "file"], "../../evil.png"))), {400, 422}, "/images/0/file"),
            ("absolute path in manifest", lambda: post_manifest(self.manifest_with(
                set_(["images", 0, "file"], "/tmp/evil.png"))), {400, 422}, "/images/0/file"),
            ("NUL in a file name", lambda: post_manifest(self.manifest_with(
                set_(["images", 0, "file"], "images/a\u0000b.png"))), {400, 422},
             "/images/0/file"),
            ("oversize JSON body", lambda: oversize_post(self.server.url, self.user,
                                                         "/v1/datasets", 2 << 20), {413}, None),
            ("wrong sha256", lambda: u.put(
                f"/v1/datasets/{ds}/files/{img0}", body=b"not the image",
                headers={"Content-Type": "application/octet-stream"}), {400, 409, 422}, img0),
            ("file not in manifest", lambda: u.put(
                f"/v1/datasets/{ds}/files/images/extra.png", body=b"x"), {404, 400, 422},
             "images/extra.png"),
            ("encoded traversal in upload path", lambda: u.put(
                f"/v1/datasets/{ds}/files/%2e%2e/%2e%2e/evil", body=b"x"), {400, 404}, None),
            ("chunk beyond stored offset", lambda: u.put(
                f"/v1/datasets/{ds}/files/{img0}", body=b"abc",
                headers={"Content-Range": "bytes 100-102/5000"}), {409, 416}, None),
            ("malformed Content-Range", lambda: u.put(
                f"/v1/datasets/{ds}/files/{img0}", body=b"abc",
                headers={"Content-Range": "bytes three-four/five"}), {400, 416}, None),
            ("zip-slip in tar", lambda: u.post(
                f"/v1/datasets/{ds}/archive", body=tar_bytes([("file", "../../evil.png", b"x")]),
                headers={"Content-Type": "application/x-tar"}), {400, 422}, "evil.png"),
            ("absolute path in tar", lambda: u.post(
                f"/v1/datasets/{ds}/archive", body=tar_bytes([("file", "/tmp/evil.png", b"x")]),
                headers={"Content-Type": "application/x-tar"}), {400, 422}, "evil.png"),
            ("symlink in tar", lambda: u.post(
                f"/v1/datasets/{ds}/archive",
                body=tar_bytes([("symlink", img0, "/etc/passwd")]),
                headers={"Content-Type": "application/x-tar"}), {400, 422}, img0),
            ("hard link in tar", lambda: u.post(
                f"/v1/datasets/{ds}/archive",
                body=tar_bytes([("hardlink", img0, "/etc/passwd")]),
                headers={"Content-Type": "application/x-tar"}), {400, 422}, img0),
            ("device file in tar", lambda: u.post(
                f"/v1/datasets/{ds}/archive", body=tar_bytes([("chardev", img0, None)]),
                headers={"Content-Type": "application/x-tar"}), {400, 422}, img0),
            ("zip-slip in zip", lambda: u.post(
                f"/v1/datasets/{ds}/archive", body=zip_bytes([("../../evil.png", b"x")]),
                headers={"Content-Type": "application/zip"}), {400, 422}, "evil.png"),
            ("not an archive", lambda: u.post(
                f"/v1/datasets/{ds}/archive", body=b"plain text, no archive",
                headers={"Content-Type": "application/zip"}), {400, 415, 422}, None),
            ("no token", lambda: anon.get("/v1/datasets"), {401}, None),
            ("wrong token", lambda: bad.get("/v1/datasets"), {401}, None),
            ("other tenant's dataset", lambda: other.get(f"/v1/datasets/{good}"), {404}, None),
            ("other tenant deletes dataset", lambda: other.delete(f"/v1/datasets/{good}"), {404},
             None),
            ("worker token on user endpoint", lambda: w.get("/v1/datasets"), {403}, None),
            ("user token on worker endpoint", lambda: u.post("/v1/worker/lease",
                                                             body={"worker": "x", "slots": 1}),
             {403}, None),
            ("job for unknown dataset", lambda: u.post(
                "/processes/reconstruct/execution", body={"dataset": "nope"}), {404, 422},
             None),
            ("job with unknown stage", lambda: u.post(
                "/processes/reconstruct/execution",
                body={"dataset": good, "options": {"stages": ["teleport"]}}), {400, 422},
             "stages"),
            ("job on uncommitted dataset", lambda: u.post(
                "/processes/reconstruct/execution", body={"dataset": ds}), {409, 422}, None),
            ("commit of incomplete dataset", lambda: u.post(f"/v1/datasets/{ds}/commit"), {409},
             img0),
            ("unknown job", lambda: u.get("/jobs/doesnotexist"), {404}, None),
            ("unknown route", lambda: u.get("/v1/teapot"), {404}, None),
            ("wrong method", lambda: u.request("PATCH", "/v1/datasets"), {405}, None),
        ]

    def check_problem(self, name, resp, allowed, field_hint):
        self.assertIn(resp.status, allowed, f"{name}: {resp}")
        ctype = resp.headers.get("content-type", "")
        self.assertTrue(ctype.startswith("application/problem+json"), f"{name}: {ctype}")
        problem = json.loads(resp.body)
        self.assertEqual(problem["status"], resp.status, name)
        self.assertTrue(problem.get("title"), name)
        self.assertTrue(problem.get("type"), name)
        if field_hint:
            said = json.dumps(problem)
            self.assertIn(field_hint, said, f"{name}: the problem does not name {field_hint}: "
                          f"{said}")

    def test_bad_input_table(self):
        cases = self.cases()
        self.assertGreaterEqual(len(cases), 25)
        for name, call, allowed, hint in cases:
            with self.subTest(case=name):
                self.check_problem(name, call(), allowed, hint)
                # The server keeps serving after every case.
                self.assertEqual(Client(self.server.url).get("/health", record=False).status, 200)

        # Raw request targets that an ordinary client would normalise.
        for target in (f"/v1/datasets/{self.open_ds}/files/../../../etc/passwd",
                       f"/v1/datasets/{self.open_ds}/files/images/%00evil"):
            status, _, _ = raw_request(self.server.url, (
                f"PUT {target} HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer {self.user}\r\n"
                f"Content-Length: 1\r\n\r\nx").encode())
            self.assertIn(status, {400, 404}, target)

        # An oversized header block is refused, not buffered forever.
        status, _, _ = raw_request(self.server.url, (
            "GET /health HTTP/1.1\r\nHost: x\r\nX-Big: " + "a" * (64 * 1024) + "\r\n\r\n").encode())
        self.assertIn(status, {400, 413, 431})

        # Nothing outside the data directory was created.
        self.assertEqual(sorted(os.listdir(self.sandbox)), self.before)
        self.assertFalse(os.path.exists("/tmp/evil.png"))
        for root, _, names in os.walk(self.data_dir):
            self.assertNotIn("evil.png", names, root)
            self.assertNotIn("evil", names, root)

        # Earlier data are intact.
        c = Client(self.server.url, self.user)
        r = c.get(f"/v1/datasets/{self.good}")
        self.assertEqual(r.status, 200)
        self.assertEqual(r.json()["status"], "ready")
        stored = {f["path"]: f for f in r.json()["files"]}
        for rel, data in self.files.items():
            self.assertEqual(stored[rel]["sha256"], sha256_bytes(data), rel)
        self.assertEqual(self.server.integrity_check(), "ok")


class ZSpecTest(unittest.TestCase):
    def test_responses_match_openapi(self):
        RECORDER.check_against_spec(self)


if __name__ == "__main__":
    unittest.main()
