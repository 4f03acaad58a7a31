#!/usr/bin/env python3
"""Fixture of the e2e tests: generates the simulator's tiny block (seed 7) into
$CITYMESH_E2E_DIR/tiny7 once; a block already there with the same simulator binary is kept."""
import hashlib
import os
import shutil
import subprocess
import sys

bin_dir = os.environ["CITYMESH_BIN_DIR"]
out = os.path.join(os.environ["CITYMESH_E2E_DIR"], "tiny7")
simulator = os.path.join(bin_dir, "citymesh-simulate")
with open(simulator, "rb") as f:
    stamp = hashlib.sha256(f.read()).hexdigest()
stamp_file = out + ".stamp"
if os.path.exists(stamp_file) and open(stamp_file).read() == stamp and \
        os.path.exists(os.path.join(out, "block.json")):
    print(f"{out}: up to date")
    sys.exit(0)
shutil.rmtree(out, ignore_errors=True)
os.makedirs(os.path.dirname(out), exist_ok=True)
subprocess.run([simulator, "--preset", "tiny", "--seed", "7", "--out", out], check=True)
with open(stamp_file, "w") as f:
    f.write(stamp)
print(f"{out}: generated")
