"""Crash consistency under load (issue [I] item 1): the server is killed with SIGKILL at 20 random
moments while clients upload a block (48 files) in 8 KiB chunks, commit it and run fanned-out jobs whose tasks two
worker processes lease, heartbeat and complete with artifacts; it restarts each time. Afterwards
every acknowledged upload byte is there with the right sha256, every job finishes, SQLite's
integrity check is ok and `citymesh-server fsck --deep` finds nothing wrong: no orphan, no
half-written file, no row without its file."""
import os
import random
import shutil
import tempfile
import threading
import time
import unittest

from harness import Client, Server, Worker, free_port, make_block, sha256_bytes

KILLS = 20
CONFIG = {"lease_seconds": 2, "max_attempts": 50, "backoff_cap_seconds": 1}
SEED = int(os.environ.get("CITYMESH_CRASH_SEED", "20261213"))


def retrying(call, deadline, what):
    """Calls `call()` until it returns a response below 500 (the server may be down)."""
    last = None
    while time.time() < deadline:
        try:
            r = call()
            if r.status < 500:
                return r
            last = r
        except OSError as e:
            last = e
        time.sleep(0.1)
    raise AssertionError(f"{what}: no answer before the deadline ({last})")


class RandomCrashTest(unittest.TestCase):
    def setUp(self):
        self.rng = random.Random(SEED)
        self.server = Server(port=free_port(), config=CONFIG).start()
        self.user = self.server.token("acme")
        worker_token = self.server.token("acme", worker=True)
        self.workers = [Worker(self.server.url, worker_token) for _ in range(2)]
        self.errors = []

    def tearDown(self):
        for w in self.workers:
            w.stop()
        self.server.cleanup()

    def upload(self, ds, files, deadline):
        """Chunked uploads that resume from HEAD after every failure, as the CLI does."""
        c = Client(self.server.url, self.user, timeout=10)
        for rel in sorted(files):
            data = files[rel]
            target = f"/v1/datasets/{ds}/files/{rel}"
            while True:
                h = retrying(lambda: c.request("HEAD", target, record=False), deadline, "HEAD")
                offset = int(h.headers.get("upload-offset", "0"))
                if h.headers.get("x-upload-complete") == "true":
                    break
                if offset >= len(data):
                    # Every byte stored, the file not finished (killed in between): the last
                    # byte again makes the server finish it, as the CLI does.
                    offset = len(data) - 1
                end = min(offset + 8 * 1024, len(data))
                try:
                    r = c.put(target, body=data[offset:end], record=False,
                              headers={"Content-Range": f"bytes {offset}-{end - 1}/{len(data)}"})
                except OSError:
                    c.close()
                    continue
                if r.status >= 500 or r.status == 409:  # 409: offset moved on; HEAD again
                    continue
                if r.status != 200:
                    raise AssertionError(f"upload of {rel} at {offset}: {r}")
                if end == len(data) and r.json().get("complete"):
                    break
        r = retrying(lambda: c.post(f"/v1/datasets/{ds}/commit", record=False), deadline,
                     "commit")
        if r.status != 200:
            raise AssertionError(f"commit: {r}")
        c.close()

    def activity(self, files, manifest, results, deadline):
        try:
            c = Client(self.server.url, self.user, timeout=10)
            r = retrying(lambda: c.post("/v1/datasets", body=manifest, record=False), deadline,
                         "create dataset")
            self.assertEqual(r.status, 201, r)
            ds = r.json()["id"]
            results["dataset"] = ds
            results["phase"] = "upload"
            self.upload(ds, files, deadline)
            results["phase"] = "jobs"
            results["jobs"] = []
            for _ in range(3):
                r = retrying(lambda: c.post(
                    "/processes/reconstruct/execution", record=False,
                    body={"dataset": ds, "options": {"stages": ["validate", "testing_sleep"],
                                                      "testing": {"tasks": 4, "seconds": 1}}}),
                    deadline, "submit")
                self.assertEqual(r.status, 201, r)
                results["jobs"].append(r.json()["jobID"])
            for job in results["jobs"]:
                while retrying(lambda: c.get(f"/jobs/{job}", record=False), deadline,
                               "job status").json()["status"] in ("accepted", "running"):
                    time.sleep(0.1)
            results["phase"] = "done"
            c.close()
        except Exception as e:  # reported by the main thread
            self.errors.append(e)

    def test_twenty_random_kills_lose_nothing(self):
        manifest, files = make_block(None, n_images=48, width=400, height=300)
        deadline = time.time() + 240
        results = {}
        t = threading.Thread(target=self.activity, args=(files, manifest, results, deadline))
        t.start()
        kills = 0
        phases = {}

        def kill(phase):
            nonlocal kills
            self.server.kill9()
            kills += 1
            phases[phase] = phases.get(phase, 0) + 1
            self.server.start()

        # First while bytes move (uploads are quick: kill often), then while tasks are leased,
        # heartbeated and completed.
        while kills < KILLS // 2 and results.get("phase") in (None, "upload"):
            time.sleep(self.rng.uniform(0.05, 0.4))
            kill(results.get("phase", "create"))
        while results.get("phase") in (None, "upload") and time.time() < deadline:
            time.sleep(0.05)
        while kills < KILLS and time.time() < deadline:
            time.sleep(self.rng.uniform(0.1, 0.7))
            kill(results.get("phase"))
        t.join(timeout=max(1, deadline - time.time()))
        self.assertFalse(self.errors, self.errors)
        self.assertEqual(kills, KILLS)
        # The kills fell while bytes were moving and while tasks were leased and completing.
        self.assertGreaterEqual(phases.get("upload", 0), 3, phases)
        self.assertGreaterEqual(phases.get("jobs", 0), 3, phases)
        print("kills per phase:", phases)
        self.assertEqual(len(results.get("jobs", [])), 3, results)

        c = Client(self.server.url, self.user)
        for job in results["jobs"]:
            while True:
                status = retrying(lambda: c.get(f"/jobs/{job}", record=False), deadline,
                                  "job status").json()
                if status["status"] in ("successful", "failed", "dismissed"):
                    break
                self.assertLess(time.time(), deadline, f"job {job} never finished: {status}")
                time.sleep(0.2)
            self.assertEqual(status["status"], "successful", (status, self.workers[0].log()))
        stored = {f["path"]: f for f in c.get(f"/v1/datasets/{results['dataset']}").json()["files"]}
        for rel, data in files.items():
            self.assertTrue(stored[rel]["complete"], rel)
            self.assertEqual(stored[rel]["sha256"], sha256_bytes(data), rel)
        c.close()
        self.assertEqual(self.server.integrity_check(), "ok")
        for w in self.workers:
            w.stop()
        self.server.stop()
        code, report, err = self.server.tool("fsck", "--data", self.server.data_dir, "--deep")
        self.assertEqual(code, 0, (report, err))
        self.assertEqual(report["problems"], [], report)
        self.assertGreaterEqual(report["artifacts_checked"], 3)


if __name__ == "__main__":
    unittest.main()
