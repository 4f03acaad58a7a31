#!/usr/bin/env python3
"""Our cloud-to-mesh distances against CloudCompare's on a real result (issue 8 "Must show"),
as one JSON line. The unit test evaluate/cloudcompare does the same on a synthetic scene; this
runs on what a job produced: the evaluate stage's cmd.ply (the reference points in the local
frame with our unsigned distance per point) and mesh.ply.

  cloudcompare_agreement.py RESULT_DIR

Needs Debian's cloudcompare (deploy/install-deps.sh). CloudCompare 2.11 writes signed distances
(by the triangle's normal); their absolute values are compared with ours."""
import json
import os
import shutil
import struct
import subprocess
import sys
import tempfile
import time


def read_cmd_ply(path):
    with open(path, "rb") as f:
        data = f.read()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    header = data[:end].decode()
    count = int(next(l for l in header.splitlines() if l.startswith("element vertex")).split()[2])
    props = [l.split()[2] for l in header.splitlines() if l.startswith("property")]
    if props != ["x", "y", "z", "red", "green", "blue", "distance"]:
        sys.exit(f"{path}: unexpected properties {props} (not a citymesh cmd.ply)")
    record = struct.Struct("<fffBBBf")
    return [record.unpack_from(data, end + i * record.size)[6] for i in range(count)]


def main():
    if len(sys.argv) != 2:
        sys.exit(__doc__)
    result = sys.argv[1]
    if shutil.which("CloudCompare") is None:
        sys.exit("CloudCompare not installed (deploy/install-deps.sh installs cloudcompare)")
    ours = read_cmd_ply(os.path.join(result, "cmd.ply"))
    work = tempfile.mkdtemp(prefix="citymesh-cloudcompare-")
    try:
        for name in ("cmd.ply", "mesh.ply"):
            shutil.copy(os.path.join(result, name), work)
        start = time.monotonic()
        subprocess.run(["CloudCompare", "-SILENT", "-NO_TIMESTAMP", "-C_EXPORT_FMT", "ASC",
                        "-PREC", "8", "-SEP", "SPACE", "-ADD_HEADER", "-O", "cmd.ply", "-O",
                        "mesh.ply", "-C2M_DIST"], cwd=work, check=True, capture_output=True,
                       env=dict(os.environ, QT_QPA_PLATFORM="offscreen"), timeout=3600)
        seconds = time.monotonic() - start
        theirs = []
        with open(os.path.join(work, "cmd_C2M_DIST.asc")) as f:
            for line in f:
                if not line.startswith("//"):
                    theirs.append(abs(float(line.split()[-1])))
    finally:
        shutil.rmtree(work, ignore_errors=True)
    if len(theirs) != len(ours):
        sys.exit(f"CloudCompare returned {len(theirs)} distances for {len(ours)} points")
    diffs = [abs(a - b) for a, b in zip(ours, theirs)]
    mean_abs_diff = sum(diffs) / len(diffs)
    print(json.dumps({"bench": "cloudcompare_agreement", "points": len(ours),
                      "mean_abs_diff_m": mean_abs_diff, "max_abs_diff_m": max(diffs),
                      "mean_m_ours": sum(ours) / len(ours),
                      "mean_m_cloudcompare": sum(theirs) / len(theirs),
                      "cloudcompare_seconds": round(seconds, 1),
                      "goal_mean_abs_diff_m": 0.001, "ok": mean_abs_diff <= 0.001}))


if __name__ == "__main__":
    main()
