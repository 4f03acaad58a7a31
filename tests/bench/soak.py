#!/usr/bin/env python3
"""Load and soak (issue [I] item 5): one citymesh-server under
  - P polling clients (wrk, keep-alive) on GET /jobs/{id} of a running job,
  - U uploading clients that create a dataset, upload its files in resumable chunks, commit it
    and delete it again, in a loop,
  - W citymesh-worker processes cycling short jobs (validate + testing_sleep) that a submitter
    keeps queued,
for D seconds. Prints one JSON line: 5xx answers (the server's own counters from /metrics, plus
wrk's non-2xx and the clients' counts), poll p99 latency, server RSS and open file descriptors
after warm-up and at the end, jobs and uploads completed.

Goals (issue 10): zero 5xx, p99 poll latency ≤ 50 ms, RSS growth ≤ 5 % after warm-up, no file
descriptor growth (fds after the load are back at the idle baseline).

`make bench` runs it for 600 s with 500 pollers, 4 uploaders and 4 workers; `make test` runs a
short version as ctest integration/soak_short (--check makes the process exit 1 when a goal that
does not depend on timing fails: 5xx, fd growth, failed jobs or uploads).

Usage: soak.py [--seconds 600] [--pollers 500] [--uploaders 4] [--workers 4] [--check]
"""
import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import threading
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "integration"))
from harness import Client, Server, Worker, committed_dataset, make_block  # noqa: E402


def rss_kib(pid):
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    return 0


def fd_count(pid):
    return len(os.listdir(f"/proc/{pid}/fd"))


def fd_targets(pid):
    """What each open descriptor points at ("socket:[123]", a file path, ...), to name a leak."""
    targets = {}
    for fd in os.listdir(f"/proc/{pid}/fd"):
        try:
            targets[int(fd)] = os.readlink(f"/proc/{pid}/fd/{fd}")
        except OSError:
            pass
    return targets


def server_5xx(client):
    text = client.get("/metrics", record=False).body.decode()
    total = 0
    for m in re.finditer(r'citymesh_http_requests_total\{[^}]*code="(\d+)"[^}]*\}\s+(\d+)', text):
        if m.group(1).startswith("5"):
            total += int(m.group(2))
    return total


class Counter:
    def __init__(self):
        self.lock = threading.Lock()
        self.values = {}

    def add(self, key, n=1):
        with self.lock:
            self.values[key] = self.values.get(key, 0) + n


def ready_dataset(client, n_images, seed):
    manifest, files = make_block(None, n_images=n_images, width=64, height=48, seed=seed)
    return committed_dataset(client, manifest, files, chunk=16 * 1024, record=False)


def uploader(url, token, stop, counts, seed):
    client = Client(url, token, timeout=60)
    round_ = 0
    while not stop.is_set():
        round_ += 1
        try:
            ds = ready_dataset(client, 6, seed * 1000 + round_)
            deleted = client.delete(f"/v1/datasets/{ds}", record=False)
            counts.add("uploads_completed")
            if deleted.status >= 500:
                counts.add("client_5xx")
        except (AssertionError, RuntimeError, OSError) as e:
            counts.add("upload_errors")
            counts.add("last_upload_error:" + str(e)[:120])
            client.close()
    client.close()


def submitter(url, token, dataset, stop, counts, queue_depth):
    client = Client(url, token, timeout=60)
    active = []
    while not stop.is_set():
        still = []
        for job in active:
            status = client.get(f"/jobs/{job}", record=False)
            if status.status >= 500:
                counts.add("client_5xx")
            state = status.json().get("status") if status.status == 200 else "unknown"
            if state == "successful":
                counts.add("jobs_successful")
            elif state in ("failed", "dismissed"):
                counts.add("jobs_failed")
            else:
                still.append(job)
        active = still
        while len(active) < queue_depth and not stop.is_set():
            r = client.post("/processes/reconstruct/execution",
                            body={"dataset": dataset,
                                  "options": {"stages": ["validate", "testing_sleep"],
                                              "testing": {"seconds": 0.3}}}, record=False)
            if r.status >= 500:
                counts.add("client_5xx")
            if r.status != 201:
                counts.add("submit_refused")
                break
            active.append(r.json()["jobID"])
        time.sleep(0.5)
    client.close()


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=int, default=600)
    parser.add_argument("--pollers", type=int, default=500)
    parser.add_argument("--uploaders", type=int, default=4)
    parser.add_argument("--workers", type=int, default=4)
    parser.add_argument("--io-threads", type=int, default=0,
                        help="the server's io_threads (config); 0 = its default (one per core)")
    parser.add_argument("--check", action="store_true",
                        help="exit 1 when 5xx, fd growth or failed jobs/uploads are seen")
    args = parser.parse_args()

    work = tempfile.mkdtemp(prefix="citymesh-soak-")
    os.makedirs(os.path.join(work, "data"))
    server = Server(data_dir=os.path.join(work, "data"),
                    config={"io_threads": args.io_threads} if args.io_threads else None).start()
    workers, threads = [], []
    stop = threading.Event()
    counts = Counter()
    try:
        token = server.token("soak")
        worker_token = server.token("soak", worker=True)
        client = Client(server.url, token)
        pid = server.proc.pid
        dataset = ready_dataset(client, 4, 1)
        # The polled job runs for the whole soak (cancelled at the end).
        long_job = client.post("/processes/reconstruct/execution",
                               body={"dataset": dataset,
                                     "options": {"stages": ["validate", "testing_sleep"],
                                                 "testing": {"seconds": args.seconds + 120}}},
                               record=False).json()["jobID"]
        client.close()
        # A two-second burst first, so the server's bounded pools (SQLite reader connections) are
        # at their resting size when the idle baseline is taken; growth past it is a leak.
        subprocess.run(["wrk", "-t2", "-c50", "-d2s", "-H", f"Authorization: Bearer {token}",
                        f"{server.url}/jobs/{long_job}"], stdout=subprocess.DEVNULL,
                       stderr=subprocess.DEVNULL, check=False)
        time.sleep(2)
        idle_fds = fd_count(pid)
        idle_targets = fd_targets(pid)

        workers = [Worker(server.url, worker_token) for _ in range(args.workers)]
        threads = [threading.Thread(target=uploader, args=(server.url, token, stop, counts, i),
                                    daemon=True) for i in range(args.uploaders)]
        threads.append(threading.Thread(target=submitter, daemon=True,
                                        args=(server.url, token, dataset, stop, counts,
                                              max(2, args.workers * 2))))
        for t in threads:
            t.start()
        wrk = subprocess.Popen(
            ["wrk", "-t2", f"-c{args.pollers}", f"-d{args.seconds}s", "--timeout", "10s",
             "--latency", "-H", f"Authorization: Bearer {token}", f"{server.url}/jobs/{long_job}"],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)

        warmup_s = max(10, args.seconds // 5)
        samples = []  # (seconds since start, rss KiB, fds)
        start = time.time()
        while wrk.poll() is None:
            samples.append((time.time() - start, rss_kib(pid), fd_count(pid)))
            time.sleep(2)
        wrk_out = wrk.stdout.read()
        stop.set()
        for t in threads:
            t.join(timeout=120)
        for w in workers:
            w.stop()
        workers = []
        time.sleep(2)
        probe = Client(server.url, token)
        probe.delete(f"/jobs/{long_job}", record=False)
        fives = server_5xx(probe)
        probe.close()
        # Closed connections take a moment to be reaped (the server notices the peer's FIN on its
        # next read); a leak stays. Wait up to 15 s for the count to settle back.
        settle_deadline = time.time() + 15
        after_fds = fd_count(pid)
        while after_fds > idle_fds and time.time() < settle_deadline:
            time.sleep(0.5)
            after_fds = fd_count(pid)
        after_targets = fd_targets(pid)
        new_targets = sorted(f"{fd} → {target}" for fd, target in after_targets.items()
                             if idle_targets.get(fd) != target)
        if os.environ.get("SOAK_DEBUG_FDS"):
            print("idle:", sorted(idle_targets.items()), "\nafter:", sorted(after_targets.items()))

        def median(values):
            values = sorted(values)
            return values[len(values) // 2] if values else 0

        after_warmup = [s for s in samples if s[0] >= warmup_s]
        rss_warm = median([s[1] for s in after_warmup[:3]])
        rss_end = median([s[1] for s in after_warmup[-3:]])
        p99 = re.search(r"99%\s+([\d.]+)(us|ms|s)\b", wrk_out)
        p99_ms = (float(p99.group(1)) * {"us": 0.001, "ms": 1.0, "s": 1000.0}[p99.group(2)]
                  if p99 else None)
        rps = re.search(r"Requests/sec:\s+([\d.]+)", wrk_out)
        non2xx = re.search(r"Non-2xx or 3xx responses:\s+(\d+)", wrk_out)
        socket_errors = re.search(r"Socket errors:.*", wrk_out)
        growth = (rss_end - rss_warm) / rss_warm if rss_warm else None
        result = {
            "bench": "soak", "seconds": args.seconds, "pollers": args.pollers,
            "io_threads": args.io_threads or os.cpu_count(),
            "uploaders": args.uploaders, "workers": args.workers,
            "server_5xx": fives, "client_5xx": counts.values.get("client_5xx", 0),
            "poll_non_2xx": int(non2xx.group(1)) if non2xx else 0,
            "poll_socket_errors": socket_errors.group(0) if socket_errors else "",
            "poll_requests_per_s": float(rps.group(1)) if rps else None, "poll_p99_ms": p99_ms,
            "rss_mib_after_warmup": round(rss_warm / 1024, 1),
            "rss_mib_end": round(rss_end / 1024, 1),
            "rss_growth": round(growth, 4) if growth is not None else None,
            "fds_idle": idle_fds, "fds_peak": max(s[2] for s in samples) if samples else None,
            "fds_after": after_fds,
            "fds_new": new_targets,
            "uploads_completed": counts.values.get("uploads_completed", 0),
            "upload_errors": counts.values.get("upload_errors", 0),
            "jobs_successful": counts.values.get("jobs_successful", 0),
            "jobs_failed": counts.values.get("jobs_failed", 0),
            "goals": {"zero_5xx": 0, "p99_ms": 50, "rss_growth": 0.05, "fd_growth": 0}}
        errors = [k for k in counts.values if k.startswith("last_upload_error:")]
        if errors:
            result["upload_error_example"] = errors[0]
        print(json.dumps(result), flush=True)
        if args.check:
            problems = []
            if fives or result["client_5xx"] or result["poll_non_2xx"]:
                problems.append("5xx or non-2xx answers")
            if after_fds > idle_fds + 2:
                problems.append(f"file descriptors {idle_fds} idle → {after_fds} after the load; "
                                f"new: {', '.join(new_targets)}")
            if result["upload_errors"] or result["jobs_failed"]:
                problems.append("failed uploads or jobs")
            if not result["uploads_completed"] or not result["jobs_successful"]:
                problems.append("no upload or no job completed")
            if problems:
                print("soak: " + "; ".join(problems) + "\n" + server.log(), file=sys.stderr)
                sys.exit(1)
    finally:
        stop.set()
        for w in workers:
            w.stop()
        server.cleanup()
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
