"""kill -9 of the server during uploads and again during a running task; after restart uploads
resume from the stored offset, the job completes, PRAGMA integrity_check is ok, no file is lost.
kill -9 of a worker mid-task: the lease expires and another worker finishes the job."""
import os
import shutil
import tempfile
import time
import unittest

from harness import (RECORDER, Client, Server, Worker, free_port, make_block, open_partial_chunk,
                     sha256_bytes, upload_file, wait_job)

CONFIG = {"lease_seconds": 3, "max_attempts": 4}


def running_stage(client, job, stage):
    r = client.get(f"/jobs/{job}", retries=5)
    if r.status != 200:
        return False
    for s in r.json()["stages"]:
        if s["name"] == stage and s["status"] == "running" and s["progress"] > 0:
            return True
    return False


def wait_for(predicate, timeout=60, what="condition"):
    deadline = time.time() + timeout
    while time.time() < deadline:
        if predicate():
            return
        time.sleep(0.1)
    raise AssertionError(f"timed out waiting for {what}")


class CrashTest(unittest.TestCase):
    def setUp(self):
        self.port = free_port()
        self.server = Server(port=self.port, config=CONFIG).start()
        self.user = self.server.token("acme")
        self.worker_token = self.server.token("acme", worker=True)
        self.tmp = tempfile.mkdtemp(prefix="citymesh-crash-")
        self.workers = []

    def tearDown(self):
        for w in self.workers:
            w.stop()
        self.server.cleanup()
        shutil.rmtree(self.tmp, ignore_errors=True)

    def restart_server(self):
        self.server.kill9()
        self.server.start()

    def upload_all(self, ds, files):
        c = Client(self.server.url, self.user)
        for rel in sorted(files):
            upload_file(c, ds, rel, files[rel], chunk=32 * 1024)
        c.close()

    def test_server_kill9_during_upload_and_task(self):
        manifest, files = make_block(None, n_images=24, width=400, height=300)
        c = Client(self.server.url, self.user)
        r = c.post("/v1/datasets", body=manifest)
        self.assertEqual(r.status, 201, r)
        ds = r.json()["id"]

        # Half of the files go up whole; one more gets two acknowledged chunks; then a third
        # chunk is on the wire (headers and half its body sent) when the server is killed.
        names = sorted(files)
        half = names[: len(names) // 2]
        for rel in half:
            upload_file(c, ds, rel, files[rel], chunk=32 * 1024)
        victim = names[len(names) // 2]
        data = files[victim]
        chunk = 32 * 1024
        self.assertGreater(len(data), 3 * chunk)
        for start in (0, chunk):
            r = c.put(f"/v1/datasets/{ds}/files/{victim}", body=data[start:start + chunk],
                      headers={"Content-Range": f"bytes {start}-{start + chunk - 1}/{len(data)}"})
            self.assertEqual(r.status, 200, r)
        sock = open_partial_chunk(self.server.url, self.user, ds, victim, data, 2 * chunk, chunk)
        time.sleep(0.3)
        self.server.kill9()
        sock.close()
        self.server.start()
        self.assertEqual(self.server.integrity_check(), "ok")

        # What the server acknowledged is still there: finished files are complete with their
        # sha256, the victim kept at least its two acknowledged chunks and never more than it got.
        c = Client(self.server.url, self.user)
        stored = {f["path"]: f for f in c.get(f"/v1/datasets/{ds}").json()["files"]}
        for rel in half:
            self.assertTrue(stored[rel]["complete"], rel)
            self.assertEqual(stored[rel]["sha256"], sha256_bytes(files[rel]), rel)
        h = c.request("HEAD", f"/v1/datasets/{ds}/files/{victim}")
        self.assertEqual(h.status, 200)
        offset = int(h.headers["upload-offset"])
        self.assertGreaterEqual(offset, 2 * chunk)
        self.assertLessEqual(offset, 2 * chunk + chunk // 2)
        for rel in names[len(names) // 2 + 1:]:
            h = c.request("HEAD", f"/v1/datasets/{ds}/files/{rel}")
            self.assertEqual(int(h.headers["upload-offset"]), 0, rel)
        # Resuming from the stored offsets completes every file.
        self.upload_all(ds, files)
        r = c.post(f"/v1/datasets/{ds}/commit")
        self.assertEqual(r.status, 200, r)
        stored = {f["path"]: f for f in c.get(f"/v1/datasets/{ds}").json()["files"]}
        for rel, data in files.items():
            self.assertEqual(stored[rel]["sha256"], sha256_bytes(data), rel)

        # A running task survives a server kill: the worker reconnects, the job completes.
        self.workers.append(Worker(self.server.url, self.worker_token))
        r = c.post("/processes/reconstruct/execution",
                   body={"dataset": ds, "options": {"stages": ["validate", "testing_sleep"],
                                                     "testing": {"seconds": 4}}})
        self.assertEqual(r.status, 201, r)
        job = r.json()["jobID"]
        wait_for(lambda: running_stage(c, job, "testing_sleep"), what="testing_sleep running")
        self.restart_server()
        c = Client(self.server.url, self.user)
        status = wait_job(c, job, timeout=120)
        self.assertEqual(status["status"], "successful", (status, self.workers[0].log()))
        self.assertEqual(self.server.integrity_check(), "ok")
        # No file lost: the dataset is intact and the validate stage saw every image.
        stored = {f["path"]: f for f in c.get(f"/v1/datasets/{ds}").json()["files"]}
        for rel, data in files.items():
            self.assertTrue(stored[rel]["complete"], rel)
            self.assertEqual(stored[rel]["sha256"], sha256_bytes(data), rel)
        c.close()

        # After both crashes the database and the files agree, every byte re-hashed.
        data_dir = self.server.data_dir
        code, report, err = self.server.tool("fsck", "--data", data_dir, "--deep")
        self.assertEqual(code, 0, (report, err))
        self.assertTrue(report["clean"], report)
        self.assertEqual(report["files_checked"], len(files) + 1)  # + block.json
        # A repair needs the directory to itself: refused while the server runs.
        code, _, err = self.server.tool("fsck", "--data", data_dir, "--repair")
        self.assertEqual(code, 2, err)
        self.assertIn("in use by another process", err)
        # A backup taken while the server runs restores into a directory that checks clean.
        backup = os.path.join(self.tmp, "backup")
        restored = os.path.join(self.tmp, "restored")
        code, summary, err = self.server.tool("backup", "--data", data_dir, "--out", backup)
        self.assertEqual(code, 0, err)
        self.assertEqual(summary["files"], len(files) + 1, summary)
        self.assertGreaterEqual(summary["artifacts"], 1, summary)
        code, report, err = self.server.tool("restore", "--from", backup, "--data", restored)
        self.assertEqual(code, 0, (report, err))
        self.assertEqual(report["problems"], [], report)
        self.assertEqual(report["artifacts_checked"], summary["artifacts"])

    def test_worker_kill9_mid_task(self):
        manifest, files = make_block(None, n_images=6, width=64, height=48)
        c = Client(self.server.url, self.user)
        ds = c.post("/v1/datasets", body=manifest).json()["id"]
        self.upload_all(ds, files)
        self.assertEqual(c.post(f"/v1/datasets/{ds}/commit").status, 200)
        first = Worker(self.server.url, self.worker_token)
        self.workers.append(first)
        r = c.post("/processes/reconstruct/execution",
                   body={"dataset": ds, "options": {"stages": ["validate", "testing_sleep"],
                                                     "testing": {"seconds": 4}}})
        job = r.json()["jobID"]
        wait_for(lambda: running_stage(c, job, "testing_sleep"), what="testing_sleep running")
        first.kill9()
        self.workers.append(Worker(self.server.url, self.worker_token))
        status = wait_job(c, job, timeout=120)
        self.assertEqual(status["status"], "successful", status)
        stage = [s for s in status["stages"] if s["name"] == "testing_sleep"][0]
        self.assertGreaterEqual(stage["attempts"], 2, stage)
        c.close()



class ZSpecTest(unittest.TestCase):
    """Runs last (classes run in name order): every JSON body seen above matches the spec."""

    def test_responses_match_openapi(self):
        RECORDER.check_against_spec(self)


if __name__ == "__main__":
    unittest.main()
