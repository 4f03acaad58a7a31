#!/usr/bin/env bash
# Installs every Debian package (and the pinned npm tools) that citymesh's build, tests and
# benchmarks need. Idempotent: a second run installs nothing and takes a few seconds.
# Run as root on Debian 12 (bookworm), e.g. `sudo deploy/install-deps.sh`.
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
top="$(cd "$here/.." && pwd)"

packages=(
  # toolchain
  build-essential cmake ninja-build ccache pkg-config git
  # libraries of the design card
  libeigen3-dev libceres-dev libopencv-dev libpcl-dev libopenmpi-dev libcgal-dev
  libboost-dev nlohmann-json3-dev libsqlite3-dev sqlite3 libdraco-dev draco
  libproj-dev proj-bin proj-data libembree-dev
  # the small kept libraries (DESIGN.md §6)
  libabsl-dev libcli11-dev libspdlog-dev libfmt-dev libvalijson-dev libarchive-dev libssl-dev
  libtbb-dev libtinygltf-dev libstb-dev libexiv2-dev libnanoflann-dev
  # tests and benchmarks
  libgtest-dev libgmock-dev libbenchmark-dev wrk curl jq zip unzip tar python3
  # the SfM baseline of the benchmarks and the COLMAP-model test (model_analyzer)
  colmap
  # the accuracy report's tests: CloudCompare's cloud-to-mesh distance as the reference, and
  # report.html rendered in headless Chromium (npm playwright-core drives it)
  cloudcompare chromium
  # the cluster tests (tests/cluster): a one-node Slurm cluster on localhost, network namespaces
  slurm-wlm munge iproute2
  # the TLS front (deploy/nginx, tests/integration/test_tls.py)
  nginx-light openssl
  # fuzzing (tests/fuzz, make bench): clang with libFuzzer and the sanitizer runtimes
  clang-14 libclang-rt-14-dev
)

missing=()
for p in "${packages[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done

if [ ${#missing[@]} -gt 0 ]; then
  echo "install-deps: installing ${#missing[@]} Debian packages: ${missing[*]}"
  if [ "$(id -u)" -ne 0 ]; then
    echo "install-deps: must run as root to install packages (try: sudo $0)" >&2
    exit 1
  fi
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq
  # No daemon of these packages (nginx, munge, slurm) is started by the install: the tests start
  # their own on loopback ports in temporary folders. policy-rc.d is Debian's switch for that.
  policy=/usr/sbin/policy-rc.d
  if [ ! -e "$policy" ]; then
    printf '#!/bin/sh\nexit 101\n' >"$policy"
    chmod +x "$policy"
    trap 'rm -f "$policy"' EXIT
  fi
  apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
else
  echo "install-deps: all ${#packages[@]} Debian packages present"
fi

# Node.js with npm: Debian's nodejs package conflicts with the npm that ships inside newer
# nodejs builds, so only install Debian's when no npm is on the machine.
if ! command -v npm >/dev/null 2>&1; then
  echo "install-deps: installing Debian nodejs + npm"
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends nodejs npm >/dev/null
fi

# npm tools used by tests (validators), pinned by tools/package-lock.json.
if [ -f "$top/tools/package.json" ]; then
  if [ ! -d "$top/tools/node_modules" ] || [ "$top/tools/package-lock.json" -nt "$top/tools/node_modules" ]; then
    echo "install-deps: installing npm tools (tools/package-lock.json)"
    (cd "$top/tools" && npm ci --no-audit --no-fund --loglevel=error && touch node_modules)
  else
    echo "install-deps: npm tools present"
  fi
fi

# The web console's npm packages (esbuild, three, and cesium + axe-core for its browser tests),
# pinned by server/web/package-lock.json; the build bundles them offline (server/web/build.mjs).
if [ -f "$top/server/web/package.json" ]; then
  if [ ! -d "$top/server/web/node_modules" ] || [ "$top/server/web/package-lock.json" -nt "$top/server/web/node_modules" ]; then
    echo "install-deps: installing the web console's npm packages (server/web/package-lock.json)"
    (cd "$top/server/web" && npm ci --no-audit --no-fund --loglevel=error && touch node_modules)
  else
    echo "install-deps: web console npm packages present"
  fi
fi
