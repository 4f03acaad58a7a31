"""cluster/netns: several worker hosts serving one server, one host cut off mid-task
(issue 11, item 5).

Three worker "hosts" run in their own network namespaces (ip netns), each joined to the server's
namespace by a veth pair on its own subnet; the server listens on 0.0.0.0. The job is the
simulator's tiny block through the real `validate` and `features` stages. While one host runs the
features task (its lease is live and it has reported progress), its link is cut (ip link set
down): its heartbeats stop, the lease expires, the task is re-queued and another host finishes
it. The job's artifacts must then be byte-identical (sha256) to those of a single-host run of the
same job on loopback. Skipped only where the kernel (or the lack of root) refuses network
namespaces.
"""
import json
import os
import shutil
import sqlite3
import subprocess
import sys
import tempfile
import time
import unittest

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "integration"))
import harness  # noqa: E402

BLOCK = os.path.join(os.environ.get("CITYMESH_E2E_DIR", ""), "tiny7")
OPTIONS = {"features": {"max_image_size_px": 480, "max_features": 500}, "reuse": False}
HOSTS = 3
LEASE_SECONDS = 4


def ip(*args, check=True):
    proc = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=30)
    if check and proc.returncode != 0:
        raise RuntimeError(f"ip {' '.join(args)}: {proc.stderr.strip()}")
    return proc


class Host:
    """A network namespace joined to the root namespace by a veth pair on 10.251.<n>.0/24."""

    def __init__(self, tag, n):
        self.ns = f"cm{tag}h{n}"
        self.outer = f"cm{tag}o{n}"  # root-namespace end (the one that is cut)
        self.inner = f"cm{tag}i{n}"
        self.server_ip = f"10.251.{n}.1"
        self.ip = f"10.251.{n}.2"
        self.worker = None

    def create(self):
        ip("netns", "add", self.ns)
        ip("link", "add", self.outer, "type", "veth", "peer", "name", self.inner)
        ip("link", "set", self.inner, "netns", self.ns)
        ip("addr", "add", f"{self.server_ip}/24", "dev", self.outer)
        ip("link", "set", self.outer, "up")
        ip("-n", self.ns, "addr", "add", f"{self.ip}/24", "dev", self.inner)
        ip("-n", self.ns, "link", "set", self.inner, "up")
        ip("-n", self.ns, "link", "set", "lo", "up")

    def start_worker(self, port, token, scratch, log_path):
        with open(log_path, "ab") as log:
            self.worker = subprocess.Popen(
                ["ip", "netns", "exec", self.ns, harness.binary("citymesh-worker"), "--server",
                 f"http://{self.server_ip}:{port}", "--token", token, "--scratch", scratch,
                 "--drain-seconds", "0"], stdout=log, stderr=log)

    def cut(self):
        ip("link", "set", self.outer, "down")

    def destroy(self):
        if self.worker and self.worker.poll() is None:
            self.worker.kill()
            self.worker.wait()
        ip("link", "del", self.outer, check=False)
        ip("netns", "del", self.ns, check=False)


def submit(url, token):
    out = subprocess.run(
        [harness.binary("citymesh"), "--server", url, "--token", token, "submit", BLOCK,
         "--stages", "validate,features", "--options", json.dumps(OPTIONS)],
        capture_output=True, text=True, timeout=120)
    if out.returncode != 0:
        raise AssertionError(f"citymesh submit exited {out.returncode}: {out.stderr}")
    return out.stdout.strip().splitlines()[-1]


def strip_measurements(value):
    if isinstance(value, dict):
        return {k: strip_measurements(v) for k, v in value.items()
                if k not in ("seconds", "resources")}
    if isinstance(value, list):
        return [strip_measurements(v) for v in value]
    return value


def query(db, sql, *args):
    con = sqlite3.connect(db, timeout=10)
    try:
        return con.execute(sql, args).fetchall()
    finally:
        con.close()


class NetnsTest(unittest.TestCase):
    def setUp(self):
        if os.geteuid() != 0:
            raise unittest.SkipTest("network namespaces need root (ip netns add)")
        probe = f"cm{os.getpid() % 100000}probe"
        made = ip("netns", "add", probe, check=False)
        if made.returncode != 0:
            raise unittest.SkipTest(f"the kernel refuses network namespaces: {made.stderr.strip()}")
        ip("netns", "del", probe, check=False)
        if not os.path.exists(os.path.join(BLOCK, "block.json")):
            raise AssertionError(f"{BLOCK}/block.json missing (fixture e2e/simulate_tiny)")
        self.tmp = tempfile.mkdtemp(prefix="citymesh-netns-")
        self.hosts = []
        self.server = None
        self.loopback_worker = None

    def tearDown(self):
        if getattr(self, "loopback_worker", None):
            self.loopback_worker.stop()
        for h in getattr(self, "hosts", []):
            h.destroy()
        if getattr(self, "server", None):
            harness.stop_process(self.server)
        if hasattr(self, "tmp"):
            shutil.rmtree(self.tmp, ignore_errors=True)

    def start_server(self):
        data = os.path.join(self.tmp, "data")
        os.makedirs(data)
        config = os.path.join(self.tmp, "config.json")
        with open(config, "w") as f:
            json.dump({"lease_seconds": LEASE_SECONDS, "backoff_cap_seconds": 1}, f)
        self.server_log = os.path.join(self.tmp, "server.log")
        with open(self.server_log, "ab") as log:
            self.server = subprocess.Popen(
                [harness.binary("citymesh-server"), "--data", data, "--listen", "0.0.0.0:0",
                 "--config", config], stdout=log, stderr=log)
        info = os.path.join(data, "server.json")
        deadline = time.time() + 30
        while not os.path.exists(info):
            if time.time() > deadline or self.server.poll() is not None:
                raise AssertionError(f"server did not start: {open(self.server_log).read()}")
            time.sleep(0.05)
        with open(info) as f:
            url = json.load(f)["url"]
        self.port = int(url.rsplit(":", 1)[1])
        self.url = f"http://127.0.0.1:{self.port}"
        self.db = os.path.join(data, "citymesh.db")

        def token(*extra):
            return subprocess.run([harness.binary("citymesh-server"), "token", "create", "--data",
                                   data, "--tenant", "survey", *extra], capture_output=True,
                                  text=True, check=True).stdout.strip()
        return token(), token("--worker")

    def wait_job(self, client, job, timeout=300):
        status = harness.wait_job(client, job, timeout=timeout)
        self.assertEqual(status["status"], "successful",
                         f"{json.dumps(status)[:2000]}\n{self.log_tail()}")

    def artifacts(self, job):
        """name → sha256 of every artifact; a stage summary (STAGE.json) → its content without
        the run's own measurements ("seconds", "resources": time and memory differ per run)."""
        out = {}
        for name, stage, sha, blob in query(
                self.db, "SELECT name, stage, sha256, blob_path FROM artifacts WHERE job_id = ?",
                job):
            if name == f"{stage}.json":
                with open(os.path.join(self.tmp, "data", blob)) as f:
                    out[name] = json.dumps(strip_measurements(json.load(f)), sort_keys=True)
            else:
                out[name] = sha
        return out

    def test_cut_host_loses_its_lease_and_the_result_matches_a_single_host_run(self):
        user, worker_token = self.start_server()
        client = harness.Client(self.url, user)
        tag = os.getpid() % 10000
        for n in range(1, HOSTS + 1):
            h = Host(tag, n)
            self.hosts.append(h)
            h.create()
        for n, h in enumerate(self.hosts):
            h.start_worker(self.port, worker_token, os.path.join(self.tmp, f"scratch{n}"),
                           os.path.join(self.tmp, f"worker{n}.log"))

        job = submit(self.url, user)
        # The features task leased by one host, which has reported progress: cut that host.
        by_pid = {h.worker.pid: h for h in self.hosts}

        def leased_features():
            rows = query(self.db, "SELECT worker, progress FROM tasks WHERE job_id = ? AND "
                         "stage = 'features' AND status = 'running'", job)
            return rows and rows[0][1] and rows[0][1] > 0 and rows[0]
        worker, _ = self.wait_until(leased_features, 120, "features to run with progress")
        victim = by_pid.get(int(worker.rsplit(":", 1)[1]))
        self.assertIsNotNone(victim, f"features leased by {worker}, not one of the hosts")
        victim.cut()

        self.wait_job(client, job)
        ((attempts, final_worker),) = query(
            self.db, "SELECT attempt, worker FROM tasks WHERE job_id = ? AND stage = 'features'",
            job)
        self.assertNotEqual(final_worker, worker, "the cut host cannot have finished the task")
        self.assertIn(int(final_worker.rsplit(":", 1)[1]),
                      [h.worker.pid for h in self.hosts if h is not victim])
        self.assertGreaterEqual(attempts, 2, "the expired lease must have been re-queued")
        # The cut host's attempt ended by lease expiry (not by a failure it reported).
        outcomes = query(self.db, "SELECT a.worker, a.outcome FROM attempts a JOIN tasks t ON "
                         "t.id = a.task_id WHERE t.job_id = ? AND t.stage = 'features' ORDER BY "
                         "a.attempt", job)
        self.assertIn((worker, "expired"), outcomes)
        networked = self.artifacts(job)
        self.assertTrue(any(name.startswith("features/") for name in networked), networked)

        # The same job on one host over loopback: the same bytes.
        for h in self.hosts:
            h.destroy()
        self.loopback_worker = harness.Worker(self.url, worker_token, extra_args=[
            "--scratch", os.path.join(self.tmp, "scratch-single")])
        single = submit(self.url, user)
        self.wait_job(client, single)
        client.close()
        single_host = self.artifacts(single)
        differ = sorted(n for n in set(single_host) | set(networked)
                        if single_host.get(n) != networked.get(n))
        self.assertEqual(differ, [], f"{len(differ)} of {len(networked)} artifacts differ")

    def wait_until(self, predicate, timeout, what):
        deadline = time.time() + timeout
        while time.time() < deadline:
            value = predicate()
            if value:
                return value
            time.sleep(0.1)
        raise AssertionError(f"timed out after {timeout} s waiting for {what}; server log: "
                             f"{self.log_tail()}")

    def log_tail(self):
        with open(self.server_log, errors="replace") as f:
            return f.read()[-3000:]


if __name__ == "__main__":
    unittest.main()
