"""cluster/slurm: citymesh workers placed by a real Slurm cluster (issue 11, item 2).

A single-node Slurm cluster is started on localhost (slurm_cluster.py). The server runs with
`--dispatch slurm` and no local workers, so every task of the job can only run on a worker that
the server's dispatcher submitted with sbatch; the test proves it by matching the worker name
recorded on each task (host:pid) with the workers that logged their start in the Slurm job
output files, and checks that the idle workers are cancelled afterwards. A second test submits
workers with deploy/slurm/submit-workers.sh (the job-array script) instead.

The job: the simulator's tiny block (fixture e2e/simulate_tiny, 107 images) through the real
`validate` and `features` stages (features at 640 px, so the test stays near a minute; the full
tiny pipeline takes 5-6 min on 2 cores and runs in e2e/pipeline_tiny).
"""
import glob
import json
import os
import sqlite3
import subprocess
import sys
import tempfile
import time
import unittest

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "integration"))
import harness  # noqa: E402
from slurm_cluster import SlurmCluster  # noqa: E402

BLOCK = os.path.join(os.environ.get("CITYMESH_E2E_DIR", ""), "tiny7")
OPTIONS = {"features": {"max_image_size_px": 640, "max_features": 1000}, "reuse": False}


def submit(server_url, token, stages):
    out = subprocess.run(
        [harness.binary("citymesh"), "--server", server_url, "--token", token, "submit", BLOCK,
         "--stages", stages, "--options", json.dumps(OPTIONS)],
        capture_output=True, text=True, timeout=120)
    if out.returncode != 0:
        raise AssertionError(f"citymesh submit exited {out.returncode}: {out.stderr}")
    return out.stdout.strip().splitlines()[-1]


def task_workers(server, job_ids):
    con = sqlite3.connect(server.db_path())
    try:
        marks = ",".join("?" * len(job_ids))
        return con.execute(f"SELECT stage, status, worker FROM tasks WHERE job_id IN ({marks})",
                           job_ids).fetchall()
    finally:
        con.close()


def started_workers(log_dir):
    """Worker names (host:pid) that logged "worker starting" in Slurm job output files."""
    names = set()
    for path in glob.glob(os.path.join(log_dir, "*.out")):
        with open(path, errors="replace") as f:
            for line in f:
                try:
                    event = json.loads(line)
                except ValueError:
                    continue
                if event.get("msg") == "worker starting" and "worker" in event:
                    names.add(event["worker"])
    return names


def wait_until(predicate, timeout, what):
    deadline = time.time() + timeout
    while time.time() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.5)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


class SlurmTest(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        if not os.path.exists(os.path.join(BLOCK, "block.json")):
            raise AssertionError(f"{BLOCK}/block.json missing: the fixture e2e/simulate_tiny "
                                 "generates it (ctest -R cluster/slurm runs it first)")
        cls.cluster = SlurmCluster()
        try:
            cls.cluster.start()
        except BaseException:
            cls.cluster.cleanup()
            raise

    @classmethod
    def tearDownClass(cls):
        cls.cluster.cleanup()

    def setUp(self):
        self.tmp = tempfile.mkdtemp(prefix="citymesh-slurm-test-", dir=self.cluster.dir)
        self.log_dir = os.path.join(self.tmp, "slurm-logs")
        os.makedirs(self.log_dir)
        self.scratch = os.path.join(self.tmp, "scratch")
        os.makedirs(os.path.join(self.tmp, "data"))

    def test_dispatch_submits_workers_that_run_the_job_and_cancels_them_when_idle(self):
        server = harness.Server(data_dir=os.path.join(self.tmp, "data"), extra_args=[
            "--dispatch", "slurm", "--dispatch-max-workers", "2", "--dispatch-poll-seconds", "1",
            "--dispatch-idle-seconds", "5", "--dispatch-log-dir", self.log_dir,
            f"--dispatch-worker-arg=--scratch={self.scratch}"])
        server.start()
        try:
            ready = wait_until(lambda: [l for l in server.log().splitlines()
                                        if "slurm dispatch ready" in l], 30,
                               "the dispatcher to start")
            name = json.loads(ready[-1])["job_name"]
            # Nothing queued: nothing submitted.
            time.sleep(2)
            self.assertEqual(self.cluster.jobs(name), [])

            token = server.token("survey")
            jobs = [submit(server.url, token, "validate,features") for _ in range(2)]
            client = harness.Client(server.url, token)
            seen_elements = set()
            deadline = time.time() + 300
            statuses = {}
            while time.time() < deadline and len(statuses) < len(jobs):
                for element, state, job_name in self.cluster.jobs(name):
                    seen_elements.add(element)
                for job in jobs:
                    status = client.get(f"/jobs/{job}", record=False).json()["status"]
                    if status in ("successful", "failed", "dismissed"):
                        statuses[job] = status
                time.sleep(0.5)
            client.close()
            self.assertEqual([statuses.get(j) for j in jobs], ["successful", "successful"],
                             f"server log: {server.log()}")

            # Every task ran on a worker that Slurm started for the dispatcher.
            tasks = task_workers(server, jobs)
            self.assertEqual(sorted({t[0] for t in tasks}), ["features", "validate"])
            self.assertTrue(all(t[1] == "done" for t in tasks), tasks)
            from_slurm = started_workers(self.log_dir)
            self.assertTrue(from_slurm, f"no worker logged its start in {self.log_dir}")
            for stage, _, worker in tasks:
                self.assertIn(worker, from_slurm, f"{stage} ran on {worker}, not a Slurm worker")
            self.assertTrue(seen_elements, "squeue never listed a dispatched worker")
            self.assertLessEqual(len(seen_elements), 2, "more workers than --dispatch-max-workers")
            self.assertIn("slurm workers submitted", server.log())

            # Idle for 5 s: the dispatcher cancels its workers (scancel), Slurm records them.
            wait_until(lambda: self.cluster.jobs(name) == [], 90, "the idle workers to be cancelled")
            self.assertIn("slurm workers cancelled", server.log())
            ended = [j for j in self.cluster.completed() if j.get("Name") == name]
            self.assertTrue(ended, "jobcomp recorded none of the dispatched workers")
            self.assertTrue(all(j["JobState"] == "CANCELLED" for j in ended),
                            [j["JobState"] for j in ended])
            # Work again: a worker is submitted; the server stops → it cancels its workers.
            submit(server.url, token, "validate")
            wait_until(lambda: self.cluster.jobs(name), 60, "a worker for the next job")
            server.stop()
            self.assertIn('"reason":"server shutting down"', server.log())
            wait_until(lambda: self.cluster.jobs(name) == [], 60,
                       "the workers to be cancelled at shutdown")
            # What the dispatcher did, for the ctest log.
            for line in server.log().splitlines():
                if '"slurm' in line:
                    print(line, file=sys.stderr)
        finally:
            server.stop()

    def test_server_without_slurm_commands_refuses_to_start(self):
        data = os.path.join(self.tmp, "data")
        proc = subprocess.run(
            [harness.binary("citymesh-server"), "--data", data, "--listen", "127.0.0.1:0",
             "--dispatch", "slurm", "--slurm-bin-dir", os.path.join(self.tmp, "no-slurm-here")],
            capture_output=True, text=True, timeout=60)
        self.assertEqual(proc.returncode, 2, proc.stderr)
        self.assertIn("cannot start the slurm dispatch", proc.stderr)
        self.assertIn("sbatch", proc.stderr)
        self.assertIn("slurm-client", proc.stderr)

    def test_submit_script_runs_workers_as_a_job_array(self):
        server = harness.Server(data_dir=os.path.join(self.tmp, "data")).start()
        try:
            token_file = os.path.join(self.tmp, "worker-token")
            with open(token_file, "w") as f:
                f.write(server.token("survey", worker=True) + "\n")
            os.chmod(token_file, 0o600)
            script = os.path.join(harness.SOURCE_DIR, "deploy", "slurm", "submit-workers.sh")
            out = subprocess.run(
                [script, "--server", server.url, "--token-file", token_file, "--workers", "2",
                 "--bin", harness.binary("citymesh-worker"), "--worker-args",
                 f"--scratch {self.scratch}", "--output", os.path.join(self.log_dir, "%A_%a.out"),
                 "--", "--cpus-per-task=1", "--job-name=citymesh-script-test"],
                capture_output=True, text=True, timeout=60)
            self.assertEqual(out.returncode, 0, out.stderr)
            slurm_job = out.stdout.strip().split(";")[0]
            self.assertTrue(slurm_job.isdigit(), out.stdout)
            wait_until(lambda: len([j for j in self.cluster.jobs("citymesh-script-test")
                                    if j[1] == "RUNNING"]) == 2, 60, "2 array elements running")

            token = server.token("survey")
            job = submit(server.url, token, "validate")
            client = harness.Client(server.url, token)
            status = harness.wait_job(client, job, timeout=120)
            client.close()
            self.assertEqual(status["status"], "successful", server.log())
            ((_, _, worker),) = task_workers(server, [job])
            self.assertIn(worker, started_workers(self.log_dir))
            # The token stays out of what Slurm shows about the job.
            shown = self.cluster.run("scontrol", "show", "job", slurm_job)
            with open(token_file) as f:
                self.assertNotIn(f.read().strip(), shown)

            self.cluster.run("scancel", slurm_job)
            wait_until(lambda: self.cluster.jobs("citymesh-script-test") == [], 60,
                       "the array to end after scancel")
        finally:
            server.stop()


if __name__ == "__main__":
    unittest.main()
