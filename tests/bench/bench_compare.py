#!/usr/bin/env python3
"""Platform-comparison benchmark (issue [G] "Must show"): the paper's experiment on a simulated
block. One server with two local workers reconstructs the same dataset three times, with the job
option platforms ["aerial"], ["aerial", "mms"] and all three (features computed once, reused),
then POST /v1/comparisons (through `citymesh compare`) puts the reports side by side.

Prints one JSON line: per region the mean cloud-to-mesh distance of each combination and its
trend, the goals of the issue (alley and facade fall from the first to the last column, the last
≤ 0.05 m, tall_building_base worse than facade in the last column) with whether they hold, and
the seconds of each job (the aerial-only job is the baseline of the ratio).

Usage: bench_compare.py [--preset small|tiny] [--seed N] [--block DIR]   (env CITYMESH_BIN_DIR)
"""
import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, "..", "integration"))
import harness  # noqa: E402

BIN = os.environ.get("CITYMESH_BIN_DIR", os.path.join(os.getcwd(), "build", "bin"))
COMBINATIONS = [["aerial"], ["aerial", "mms"], ["aerial", "mms", "backpack"]]


def wait(client, job, timeout_s):
    deadline = time.time() + timeout_s
    while time.time() < deadline:
        status = client.get(f"/jobs/{job}", record=False).json()
        if status["status"] in ("successful", "failed", "dismissed"):
            return status
        time.sleep(5)
    raise TimeoutError(f"job {job} did not finish in {timeout_s} s")


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--preset", default="small", choices=["tiny", "small"])
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--block", help="use this block folder instead of simulating one")
    parser.add_argument("--timeout-s", type=int, default=6 * 3600, help="per job")
    args = parser.parse_args()

    work = tempfile.mkdtemp(prefix="citymesh-bench-compare-")
    server = None
    try:
        block = args.block
        if not block:
            block = os.path.join(work, "block")
            subprocess.run([os.path.join(BIN, "citymesh-simulate"), "--preset", args.preset,
                            "--seed", str(args.seed), "--out", block], check=True,
                           stdout=subprocess.DEVNULL)
        server = harness.Server(data_dir=os.path.join(work, "data"), local_workers=2)
        os.makedirs(server.data_dir)
        server.start()
        token = server.token("bench")
        env = dict(os.environ, CITYMESH_SERVER=server.url, CITYMESH_TOKEN=token)
        client = harness.Client(server.url, token)

        jobs, seconds = [], []
        dataset = None
        for platforms in COMBINATIONS:
            started = time.time()
            if dataset is None:
                out = subprocess.run([os.path.join(BIN, "citymesh"), "submit", block,
                                      "--platforms", ",".join(platforms)],
                                     check=True, capture_output=True, text=True, env=env)
                job = out.stdout.strip().splitlines()[-1]
                dataset = client.get(f"/jobs/{job}", record=False).json()["dataset"]
            else:
                answer = client.post("/processes/reconstruct/execution",
                                     {"dataset": dataset, "options": {"platforms": platforms}},
                                     record=False)
                if answer.status != 201:
                    raise RuntimeError(answer.body)
                job = answer.json()["jobID"]
            status = wait(client, job, args.timeout_s)
            seconds.append(round(time.time() - started, 1))
            if status["status"] != "successful":
                raise RuntimeError(f"{platforms}: job {job} {status['status']}: "
                                   f"{status.get('message')}")
            jobs.append(job)

        out_dir = os.path.join(work, "comparison")
        subprocess.run([os.path.join(BIN, "citymesh"), "compare", *jobs, "--out", out_dir],
                       check=True, env=env, stdout=sys.stderr)
        with open(os.path.join(out_dir, "comparison.json")) as f:
            comparison = json.load(f)
        rows = {r["name"]: r for r in comparison["regions"]}

        def means(name):
            return [c["mean_m"] if c else None for c in rows[name]["cells"]] if name in rows else None

        goals = {}
        for name in ("alley", "facade"):
            m = means(name)
            goals[f"{name}_falls"] = bool(m and None not in m and m[0] > m[-1]
                                          and rows[name]["trend"] == "falls")
            goals[f"{name}_last_le_0.05m"] = bool(m and m[-1] is not None and m[-1] <= 0.05)
        glass, facade = means("tall_building_base"), means("facade")
        goals["glass_worse_than_facade"] = bool(glass and facade and glass[-1] is not None
                                                and facade[-1] is not None
                                                and glass[-1] > facade[-1])
        print(json.dumps({"bench": "platform_comparison", "preset": args.preset,
                          "block": comparison["block"],
                          "columns": [c["label"] for c in comparison["columns"]],
                          "mean_m": {n: {"cells": means(n), "trend": rows[n]["trend"]}
                                     for n in rows},
                          "overall_mean_m": [c["mean_m"] for c in comparison["overall"]["cells"]],
                          "job_seconds": seconds,
                          "seconds_ratio_to_aerial_only": [round(s / seconds[0], 2)
                                                           for s in seconds],
                          "goals": goals}))
    finally:
        if server is not None:
            server.cleanup()
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
