"""Server benchmarks (issue [A]), printed as JSON lines:
- upload throughput on loopback as a ratio to a plain file write (+fsync) of the same bytes,
  measured in the same run (goal >= 0.7): the median of CITYMESH_BENCH_UPLOAD_ROUNDS pairs;
- GET /jobs/{id} with 200 concurrent keep-alive connections (wrk) while a job runs:
  requests/s and p99 latency (goal >= 5,000 req/s, p99 <= 20 ms on 2 cores).
"""
import hashlib
import json
import os
import re
import resource
import shutil
import subprocess
import sys
import tempfile
import time

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "integration"))
from harness import Client, Server, Worker, make_block, upload_file  # noqa: E402

UPLOAD_MIB = int(os.environ.get("CITYMESH_BENCH_UPLOAD_MIB", "512"))
UPLOAD_ROUNDS = int(os.environ.get("CITYMESH_BENCH_UPLOAD_ROUNDS", "5"))


CURL_VERSION = subprocess.run(["curl", "--version"], capture_output=True,
                              text=True).stdout.split("\n")[0].split(" (")[0]


def process_cpu_seconds(pid):
    """User + system CPU time of a process (all its threads) so far."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def plain_write_seconds(src, dst):
    start = time.perf_counter()
    with open(src, "rb") as fin, open(dst, "wb") as fout:
        while True:
            chunk = fin.read(8 << 20)
            if not chunk:
                break
            fout.write(chunk)
        fout.flush()
        os.fsync(fout.fileno())
    return time.perf_counter() - start


def bench_upload(server, token, workdir):
    size = UPLOAD_MIB << 20
    src = os.path.join(workdir, "big.bin")
    h = hashlib.sha256()
    with open(src, "wb") as f:
        for _ in range(UPLOAD_MIB):
            block = os.urandom(1 << 20)
            h.update(block)
            f.write(block)
    manifest, _ = make_block(None, n_images=4, width=32, height=24)
    manifest["reference"] = {"file": "reference/big.ply", "kind": "lidar"}
    c = Client(server.url, token)
    # Warm the page cache for both sides alike.
    plain_write_seconds(src, os.path.join(workdir, "warm.bin"))
    os.unlink(os.path.join(workdir, "warm.bin"))
    # The machines are shared and noisy: ROUNDS pairs of (plain write, upload) back to back, each
    # upload into a new dataset; the ratio reported is the median of the per-pair ratios.
    rounds = []
    for _ in range(UPLOAD_ROUNDS):
        baseline = plain_write_seconds(src, os.path.join(workdir, "copy.bin"))
        os.unlink(os.path.join(workdir, "copy.bin"))
        ds = c.post("/v1/datasets", body=manifest).json()["id"]
        # The client is curl (C, libcurl), not Python: its CPU time is reported so a reader can
        # see that the ratio measures the server, not the client.
        client_before = resource.getrusage(resource.RUSAGE_CHILDREN)
        server_cpu_before = process_cpu_seconds(server.proc.pid)
        start = time.perf_counter()
        out = subprocess.run(
            ["curl", "-sS", "-o", "/dev/null", "-w", "%{http_code}", "-T", src,
             "-H", f"Authorization: Bearer {token}", "-H", f"X-Content-SHA256: {h.hexdigest()}",
             "-H", "Content-Type: application/octet-stream",
             f"{server.url}/v1/datasets/{ds}/files/reference/big.ply"],
            capture_output=True, text=True)
        upload = time.perf_counter() - start
        server_cpu = process_cpu_seconds(server.proc.pid) - server_cpu_before
        client_after = resource.getrusage(resource.RUSAGE_CHILDREN)
        client_cpu = (client_after.ru_utime - client_before.ru_utime
                      + client_after.ru_stime - client_before.ru_stime)
        ok = out.stdout.strip() in ("200", "201")
        rounds.append({"http_status": out.stdout.strip(), "upload_s": round(upload, 3),
                       "plain_write_s": round(baseline, 3), "server_cpu_s": round(server_cpu, 2),
                       "client_cpu_s": round(client_cpu, 2),
                       "ratio": round(baseline / upload, 3) if ok else 0.0})
    median = sorted(rounds, key=lambda r: r["ratio"])[len(rounds) // 2]
    return {"bench": "upload_loopback", "mib": UPLOAD_MIB,
            "http_status": ",".join(sorted({r["http_status"] for r in rounds})),
            "client": CURL_VERSION + " -T (one PUT, Content-Length, X-Content-SHA256)",
            "baseline": "python write 8 MiB blocks + fsync, same bytes, same filesystem",
            "upload_mib_s": round(UPLOAD_MIB / median["upload_s"], 1),
            "plain_write_mib_s": round(UPLOAD_MIB / median["plain_write_s"], 1),
            "ratio": median["ratio"], "ratios": [r["ratio"] for r in rounds],
            "rounds": rounds, "goal_ratio": 0.7}


def bench_poll(server, token, worker_token):
    manifest, files = make_block(None, n_images=4, width=32, height=24)
    c = Client(server.url, token)
    ds = c.post("/v1/datasets", body=manifest).json()["id"]
    for rel, data in files.items():
        upload_file(c, ds, rel, data)
    c.post(f"/v1/datasets/{ds}/commit")
    worker = Worker(server.url, worker_token)
    job = c.post("/processes/reconstruct/execution",
                 body={"dataset": ds, "options": {"stages": ["validate", "testing_sleep"],
                                                   "testing": {"seconds": 60}}}).json()["jobID"]
    time.sleep(1.0)
    state_before = c.get(f"/jobs/{job}").json()["status"]
    out = subprocess.run(
        ["wrk", "-t2", "-c200", "-d10s", "--latency", "-H", f"Authorization: Bearer {token}",
         f"{server.url}/jobs/{job}"], capture_output=True, text=True)
    worker.stop()
    text = out.stdout
    rps = float(re.search(r"Requests/sec:\s+([\d.]+)", text).group(1))
    p99 = re.search(r"99%\s+([\d.]+)(us|ms|s)", text)
    scale = {"us": 0.001, "ms": 1.0, "s": 1000.0}[p99.group(2)]
    non2xx = re.search(r"Non-2xx or 3xx responses:\s+(\d+)", text)
    errors = re.search(r"Socket errors:.*", text)
    return {"bench": "poll_job_status", "connections": 200, "job_state": state_before,
            "requests_per_s": rps, "p99_ms": round(float(p99.group(1)) * scale, 2),
            "non_2xx": int(non2xx.group(1)) if non2xx else 0,
            "socket_errors": errors.group(0) if errors else "",
            "goal_requests_per_s": 5000, "goal_p99_ms": 20}


def main():
    workdir = tempfile.mkdtemp(prefix="citymesh-bench-")
    os.makedirs(os.path.join(workdir, "data"))
    server = Server(data_dir=os.path.join(workdir, "data")).start()
    try:
        token = server.token("bench")
        worker_token = server.token("bench", worker=True)
        print(json.dumps(bench_upload(server, token, workdir)), flush=True)
        print(json.dumps(bench_poll(server, token, worker_token)), flush=True)
    finally:
        server.cleanup()
        shutil.rmtree(workdir, ignore_errors=True)


if __name__ == "__main__":
    main()
