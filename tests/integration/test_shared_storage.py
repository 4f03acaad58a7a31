"""Loopback integration, shared storage (issue [J] item 4): a worker started with
--shared-data DIR (the server's data directory, as an NFS or Lustre mount would show it on a
compute node) reads its inputs in place and writes its outputs into the data directory instead of
streaming them through the server; the server still hashes every output. The same job run by a
streaming worker gives byte-identical artifacts. Real server, worker processes, SQLite."""
import json
import os
import re
import shutil
import tempfile
import unittest

from harness import Client, Server, Worker, committed_dataset, make_block, wait_job

STAGES = ["validate", "features", "match"]


def put_count(client):
    """PUT requests the server has answered so far (any status), from /metrics."""
    text = client.get("/metrics", record=False).body.decode()
    return sum(int(float(n)) for n in
               re.findall(r'^citymesh_http_requests_total\{method="PUT",[^}]*\} (\S+)$', text,
                          re.MULTILINE))


def without_volatile(value):
    if isinstance(value, dict):
        return {k: without_volatile(v) for k, v in value.items()
                if not re.search(r"seconds|_s$|time|job|created|started|finished|resources", k)}
    if isinstance(value, list):
        return [without_volatile(v) for v in value]
    return value


class SharedStorageTest(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.server = Server().start()
        cls.user = cls.server.token("acme")
        cls.worker_token = cls.server.token("acme", worker=True)
        cls.tmp = tempfile.mkdtemp(prefix="citymesh-shared-")

    @classmethod
    def tearDownClass(cls):
        cls.server.cleanup()
        shutil.rmtree(cls.tmp, ignore_errors=True)

    def run_job(self, c, ds, worker_args):
        worker = Worker(self.server.url, self.worker_token, extra_args=worker_args)
        try:
            before = put_count(c)
            # No reuse: the second job must compute its features itself, through its own worker.
            r = c.post("/processes/reconstruct/execution",
                       body={"dataset": ds, "options": {"stages": STAGES, "reuse": False}})
            self.assertEqual(r.status, 201, r)
            status = wait_job(c, r.json()["jobID"], timeout=300)
            self.assertEqual(status["status"], "successful", (status, worker.log()))
            puts = put_count(c) - before
        finally:
            worker.stop()
        results = c.get(f"/jobs/{status['jobID']}/results").json()
        # Data artifacts by sha256; the JSON summaries by content without their timings and ids,
        # which differ from run to run whoever stores the file.
        artifacts = {}
        for a in results["artifacts"]:
            if a["name"].endswith(".json"):
                body = c.get(f"/jobs/{status['jobID']}/artifacts/{a['name']}").body
                artifacts[a["name"]] = without_volatile(json.loads(body))
            else:
                artifacts[a["name"]] = a["sha256"]
        with open(worker.log_path, "rb") as f:
            log = [json.loads(line) for line in f.read().decode("utf-8", "replace").splitlines()
                   if line.startswith("{")]
        return artifacts, puts, log

    def test_shared_worker_matches_streaming_worker(self):
        manifest, files = make_block(os.path.join(self.tmp, "block"), n_images=5)
        c = Client(self.server.url, self.user)
        ds = committed_dataset(c, manifest, files)

        streamed, streamed_puts, _ = self.run_job(c, ds, [])
        self.assertGreater(streamed_puts, 0, "the streaming worker uploads its outputs")
        self.assertIn("features.json", streamed)

        shared, shared_puts, log = self.run_job(c, ds, ["--shared-data", self.server.data_dir])
        # Nothing went through PUT: every output was placed in the data directory and hashed by
        # the server; and every input of every task was read in place.
        self.assertEqual(shared_puts, 0)
        leased = [e for e in log if e.get("msg") == "task leased"]
        in_place = [e for e in log if e.get("msg") == "inputs read in place"]
        self.assertEqual(len(leased), len(STAGES), log)
        self.assertEqual(len(in_place), len(STAGES), log)
        for e in in_place:
            self.assertEqual(e["in_place"], e["inputs"], e)
        self.assertFalse([e for e in log if "uploading" in e.get("msg", "")], log)
        # The same bytes as the streamed run.
        self.maxDiff = None
        self.assertEqual(shared, streamed)
        # No placed file is left behind in the data directory.
        leftovers = [os.path.join(d, f) for d, _, fs in os.walk(self.server.data_dir)
                     for f in fs if ".placed" in d]
        self.assertEqual(leftovers, [])

    def test_worker_refuses_a_missing_shared_directory(self):
        worker = Worker(self.server.url, self.worker_token,
                        extra_args=["--shared-data", os.path.join(self.tmp, "absent")])
        self.assertEqual(worker.proc.wait(timeout=30), 2)
        self.assertIn("--shared-data", worker.log())


if __name__ == "__main__":
    unittest.main()
