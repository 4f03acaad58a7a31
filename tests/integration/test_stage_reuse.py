"""Loopback integration: a second job on the same dataset reuses the features of the first (same
features options) instead of extracting them again, shares the very same artifact bytes, and a
job with other features options or {"reuse": false} extracts anew. Real server, worker, SQLite."""
import os
import shutil
import tempfile
import unittest

from harness import Client, Server, Worker, committed_dataset, make_block, quote_path, wait_job


class StageReuseTest(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.server = Server().start()
        cls.user = cls.server.token("acme")
        cls.worker = Worker(cls.server.url, cls.server.token("acme", worker=True))
        cls.tmp = tempfile.mkdtemp(prefix="citymesh-reuse-")

    @classmethod
    def tearDownClass(cls):
        cls.worker.stop()
        cls.server.cleanup()
        shutil.rmtree(cls.tmp, ignore_errors=True)

    def run_job(self, c, ds, options):
        r = c.post("/processes/reconstruct/execution",
                   body={"dataset": ds, "options": {"stages": ["validate", "features"], **options}})
        self.assertEqual(r.status, 201, r)
        status = wait_job(c, r.json()["jobID"], timeout=300)
        self.assertEqual(status["status"], "successful", status)
        return status

    def features_of(self, c, job):
        r = c.get(f"/jobs/{job}/results")
        self.assertEqual(r.status, 200, r)
        return {a["name"]: a["sha256"] for a in r.json()["artifacts"]
                if a["name"].startswith("features/") or a["name"] == "features.json"}

    def test_second_job_reuses_features(self):
        manifest, files = make_block(os.path.join(self.tmp, "block"), n_images=6)
        c = Client(self.server.url, self.user)
        ds = committed_dataset(c, manifest, files)

        first = self.run_job(c, ds, {})
        stage = {s["name"]: s for s in first["stages"]}["features"]
        self.assertNotIn("reused", stage.get("message", ""))
        first_features = self.features_of(c, first["jobID"])
        self.assertEqual(len(first_features), 6 + 1, first_features)  # 6 images + features.json

        second = self.run_job(c, ds, {})
        stage = {s["name"]: s for s in second["stages"]}["features"]
        self.assertIn(f"reused from job {first['jobID']}", stage["message"])
        self.assertEqual(self.features_of(c, second["jobID"]), first_features)
        # The shared artifact downloads from the second job.
        name = sorted(first_features)[0]
        body = c.get(f"/jobs/{second['jobID']}/artifacts/{quote_path(name)}")
        self.assertEqual(body.status, 200)

        # Other features options, or reuse switched off: extracted again.
        for options in ({"features": {"max_features": 500}}, {"reuse": False}):
            other = self.run_job(c, ds, options)
            stage = {s["name"]: s for s in other["stages"]}["features"]
            self.assertNotIn("reused", stage.get("message", ""), options)
        c.close()


if __name__ == "__main__":
    unittest.main()
