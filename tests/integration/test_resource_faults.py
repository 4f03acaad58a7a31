"""Resource faults (issue [I] item 2).

Disk full while uploading: the server's data directory lives on a small tmpfs. The upload that runs out of space gets 507 problem+json, the server keeps serving, nothing
acknowledged is lost or corrupted, and after space is freed the upload resumes from HEAD's offset
and the dataset commits with every sha256 right.

Memory: a stage that allocates past the worker's --memory-limit fails with a message naming the
limit, is retried per max_attempts, and the job fails with that message."""
import os
import shutil
import subprocess
import tempfile
import unittest

from harness import Client, Server, Worker, make_block, sha256_bytes, upload_file, wait_job

MIB = 1024 * 1024


def mount_tmpfs(path, size_mib):
    return subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size_mib}m", "tmpfs", path],
                          capture_output=True, text=True)


class DiskFullTest(unittest.TestCase):
    def setUp(self):
        if os.geteuid() != 0:
            self.skipTest("needs root to mount a small tmpfs")
        self.mnt = tempfile.mkdtemp(prefix="citymesh-full-")
        mounted = mount_tmpfs(self.mnt, 3)
        if mounted.returncode != 0:
            os.rmdir(self.mnt)
            self.skipTest(f"cannot mount a tmpfs here: {mounted.stderr.strip()}")
        self.server = Server(data_dir=os.path.join(self.mnt, "data"))
        os.makedirs(self.server.data_dir)
        self.server.start()
        self.user = self.server.token("acme")

    def tearDown(self):
        if not hasattr(self, "server"):
            return
        self.server.stop()
        subprocess.run(["umount", self.mnt], capture_output=True)
        shutil.rmtree(self.mnt, ignore_errors=True)
        for path in (self.server.log_path,):
            try:
                os.unlink(path)
            except OSError:
                pass

    def test_upload_on_a_full_disk_answers_507_and_resumes_after_space_is_freed(self):
        # Six noisy 800×600 PNGs (≈ 1.4 MiB each) cannot fit into 3 MiB.
        manifest, files = make_block(None, n_images=6, width=800, height=600)
        c = Client(self.server.url, self.user)
        r = c.post("/v1/datasets", body=manifest)
        self.assertEqual(r.status, 201, r)
        ds = r.json()["id"]
        names = sorted(files)
        refused = None
        for rel in names:
            data = files[rel]
            r = c.put(f"/v1/datasets/{ds}/files/{rel}", body=data,
                      headers={"Content-Range": f"bytes 0-{len(data) - 1}/{len(data)}"})
            if r.status != 200:
                refused = (rel, r)
                break
        self.assertIsNotNone(refused, "the disk never filled up")
        rel, r = refused
        self.assertEqual(r.status, 507, r)
        self.assertEqual(r.headers.get("content-type"), "application/problem+json", r)
        problem = r.json()
        self.assertTrue(problem["type"].endswith("insufficient-storage"), problem)
        self.assertIn("disk is full", problem["detail"])
        # The server keeps serving, and what it acknowledged is intact.
        self.assertEqual(c.get("/health").status, 200)
        stored = {f["path"]: f for f in c.get(f"/v1/datasets/{ds}").json()["files"]}
        for done in names[:names.index(rel)]:
            self.assertTrue(stored[done]["complete"], done)
            self.assertEqual(stored[done]["sha256"], sha256_bytes(files[done]), done)
        self.assertFalse(stored[rel]["complete"])
        self.assertEqual(self.server.integrity_check(), "ok")

        # Free space; every upload resumes from its stored offset and the dataset commits.
        grown = subprocess.run(["mount", "-o", "remount,size=64m", self.mnt],
                               capture_output=True, text=True)
        self.assertEqual(grown.returncode, 0, grown.stderr)
        for name in names:
            upload_file(c, ds, name, files[name], chunk=4 * MIB)
        r = c.post(f"/v1/datasets/{ds}/commit")
        self.assertEqual(r.status, 200, r)
        stored = {f["path"]: f for f in c.get(f"/v1/datasets/{ds}").json()["files"]}
        for name, data in files.items():
            self.assertEqual(stored[name]["sha256"], sha256_bytes(data), name)
        c.close()
        code, report, err = self.server.tool("fsck", "--data", self.server.data_dir, "--deep")
        self.assertEqual(code, 0, (report, err))
        self.assertEqual(report["problems"], [], report)


class MemoryLimitTest(unittest.TestCase):
    def setUp(self):
        self.server = Server(config={"max_attempts": 2, "backoff_cap_seconds": 1},
                             extra_args=["--enable-test-stages"]).start()
        self.user = self.server.token("acme")
        self.worker = Worker(self.server.url, self.server.token("acme", worker=True),
                             extra_args=["--memory-limit", str(1024 * MIB)])

    def tearDown(self):
        self.worker.stop()
        self.server.cleanup()

    def test_a_stage_over_the_memory_limit_fails_the_job_with_that_message(self):
        manifest, files = make_block(None, n_images=6, width=64, height=48)
        c = Client(self.server.url, self.user)
        ds = c.post("/v1/datasets", body=manifest).json()["id"]
        for rel, data in files.items():
            upload_file(c, ds, rel, data)
        self.assertEqual(c.post(f"/v1/datasets/{ds}/commit").status, 200)
        r = c.post("/processes/reconstruct/execution",
                   body={"dataset": ds, "options": {"stages": ["validate", "testing_sleep"],
                                                     "testing": {"seconds": 0, "memory_mb": 3072}}})
        self.assertEqual(r.status, 201, r)
        status = wait_job(c, r.json()["jobID"], timeout=120)
        self.assertEqual(status["status"], "failed", status)
        expected = f"stage exceeded memory limit of {1024 * MIB} bytes"
        self.assertIn(expected, status["message"], status)
        stage = {s["name"]: s for s in status["stages"]}["testing_sleep"]
        self.assertEqual(stage["status"], "failed", stage)
        self.assertEqual(stage["attempts"], 2, stage)  # retried once, as max_attempts says
        self.assertEqual({s["name"]: s for s in status["stages"]}["validate"]["status"],
                         "successful")
        c.close()


if __name__ == "__main__":
    unittest.main()
