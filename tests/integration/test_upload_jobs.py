"""Loopback integration: server + 2 worker processes; 3 clients upload a 50-file block in parallel,
every file in chunks, one chunk sent twice and one connection cut mid-chunk; commit; run a job;
poll and stream events; fetch results; every sha256 matches."""
import json
import os
import shutil
import tempfile
import threading
import unittest

from harness import (RECORDER, Client, Server, Worker, cut_upload_mid_chunk, make_block,
                     quote_path, read_sse, sha256_bytes, upload_file, wait_job)


class UploadAndJobTest(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.server = Server().start()
        cls.user = cls.server.token("acme")
        cls.workers = [Worker(cls.server.url, cls.server.token("acme", worker=True))
                       for _ in range(2)]
        cls.tmp = tempfile.mkdtemp(prefix="citymesh-block-")

    @classmethod
    def tearDownClass(cls):
        for w in cls.workers:
            w.stop()
        cls.server.cleanup()
        shutil.rmtree(cls.tmp, ignore_errors=True)

    def test_parallel_chunked_upload_then_job(self):
        manifest, files = make_block(os.path.join(self.tmp, "block"), n_images=48)
        self.assertEqual(len(files) + 1, 50)  # 48 images + 1 mask + block.json

        c = Client(self.server.url, self.user)
        r = c.post("/v1/datasets", body=manifest)
        self.assertEqual(r.status, 201, r)
        dataset = r.json()
        ds = dataset["id"]
        expected = {f["path"] for f in dataset["files"]}
        # Every file the manifest names is expected; the manifest itself is stored as block.json.
        self.assertTrue(set(files) <= expected, expected ^ set(files))
        self.assertTrue(expected - set(files) <= {"block.json"}, expected - set(files))

        # One connection is cut half-way through a chunk before the clients start: the server must
        # keep only whole, acknowledged bytes, and HEAD must tell the clients where to resume.
        victim = sorted(files)[5]
        cut_upload_mid_chunk(self.server.url, self.user, ds, victim, files[victim], 0, 64 * 1024)

        paths = sorted(files)
        errors = []

        def client_job(k):
            cc = Client(self.server.url, self.user)
            try:
                for i, rel in enumerate(paths[k::3]):
                    upload_file(cc, ds, rel, files[rel], chunk=48 * 1024,
                                resend_one=(k == 0 and i == 0))
            except Exception as e:  # noqa: BLE001 - reported below
                errors.append(f"client {k}: {e}")
            finally:
                cc.close()

        threads = [threading.Thread(target=client_job, args=(k,)) for k in range(3)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        self.assertEqual(errors, [])

        r = c.post(f"/v1/datasets/{ds}/commit")
        self.assertEqual(r.status, 200, r)
        self.assertEqual(r.json()["status"], "ready")

        # Every stored file has the sha256 of what we sent.
        r = c.get(f"/v1/datasets/{ds}")
        self.assertEqual(r.status, 200, r)
        stored = {f["path"]: f for f in r.json()["files"]}
        for rel, data in files.items():
            self.assertTrue(stored[rel]["complete"], rel)
            self.assertEqual(stored[rel]["sha256"], sha256_bytes(data), rel)
            self.assertEqual(stored[rel]["stored_bytes"], len(data), rel)

        # A job with the validate stage and a testing stage that reports progress slowly.
        r = c.post("/processes/reconstruct/execution",
                   body={"dataset": ds, "options": {"stages": ["validate", "testing_sleep"],
                                                     "testing": {"seconds": 3, "tasks": 2}}})
        self.assertEqual(r.status, 201, r)
        self.assertTrue(r.headers["location"].endswith("/jobs/" + r.json()["jobID"]))
        job = r.json()["jobID"]

        seen = []
        events = read_sse(self.server.url, self.user, f"/jobs/{job}/events",
                          stop_when=lambda ev, data: ev == "status" and json.loads(data)["status"]
                          in ("successful", "failed", "dismissed"), timeout=120)
        for ev, data in events:
            if ev == "status":
                seen.append(json.loads(data))
                RECORDER.record("GET", f"/jobs/{job}", 200, "application/json", data.encode())
        self.assertTrue(seen, "no status events")
        self.assertEqual(seen[-1]["status"], "successful", seen[-1])
        progresses = [s["progress"] for s in seen]
        self.assertEqual(progresses, sorted(progresses), "progress went backwards")
        self.assertTrue(any(0 < p < 100 for p in progresses),
                        f"progress only moved at the ends: {progresses}")

        status = wait_job(c, job)
        self.assertEqual(status["status"], "successful", status)
        self.assertEqual(status["progress"], 100)
        self.assertEqual([s["status"] for s in status["stages"]], ["successful", "successful"])

        # Results: every artifact downloads with its advertised sha256; validate.json is real.
        r = c.get(f"/jobs/{job}/results")
        self.assertEqual(r.status, 200, r)
        artifacts = r.json()["artifacts"]
        names = {a["name"] for a in artifacts}
        self.assertIn("validate.json", names)
        for a in artifacts:
            body = c.get(f"/jobs/{job}/artifacts/{quote_path(a['name'])}")
            self.assertEqual(body.status, 200, a)
            self.assertEqual(sha256_bytes(body.body), a["sha256"], a)
            self.assertEqual(len(body.body), a["size"], a)
        summary = json.loads(c.get(f"/jobs/{job}/artifacts/validate.json").body)
        total_images = sum(v for v in _numbers_named(summary, "images"))
        self.assertGreaterEqual(total_images, 48, summary)

        # Range and ETag on an artifact.
        r = c.get(f"/jobs/{job}/artifacts/validate.json", headers={"Range": "bytes=0-9"},
                  record=False)
        self.assertEqual(r.status, 206)
        self.assertEqual(len(r.body), 10)
        etag = c.get(f"/jobs/{job}/artifacts/validate.json").headers["etag"]
        r = c.get(f"/jobs/{job}/artifacts/validate.json", headers={"If-None-Match": etag},
                  record=False)
        self.assertEqual(r.status, 304)

        log = c.get(f"/jobs/{job}/log", record=False)
        self.assertEqual(log.status, 200)
        self.assertIn("validate", log.body.decode())
        c.close()



def _numbers_named(doc, key):
    """Every integer found under a key named `key` (or key `total` inside it) in a JSON tree."""
    out = []
    if isinstance(doc, dict):
        for k, v in doc.items():
            if k == key and isinstance(v, int):
                out.append(v)
            elif k == key and isinstance(v, dict) and isinstance(v.get("total"), int):
                out.append(v["total"])
            else:
                out.extend(_numbers_named(v, key))
    elif isinstance(doc, list):
        for v in doc:
            out.extend(_numbers_named(v, key))
    return out[:1]


class ZSpecTest(unittest.TestCase):
    """Runs last (classes run in name order): every JSON body seen above matches the spec."""

    def test_responses_match_openapi(self):
        RECORDER.check_against_spec(self)


if __name__ == "__main__":
    unittest.main()
