#!/bin/sh
# ctest wrapper for the npm tools: runs "$@" from the repository root, or exits 77 (ctest
# SKIP_RETURN_CODE) with a clear message when tools/node_modules has not been installed.
here="$(cd "$(dirname "$0")" && pwd)"
if [ ! -d "$here/node_modules" ]; then
  echo "SKIP: $here/node_modules is missing; run deploy/install-deps.sh (npm ci in tools/)"
  exit 77
fi
if ! command -v node >/dev/null 2>&1; then
  echo "SKIP: node is not installed; run deploy/install-deps.sh"
  exit 77
fi
cd "$here/.." || exit 1
PATH="$here/node_modules/.bin:$PATH"
export PATH REDOCLY_TELEMETRY=off NO_UPDATE_NOTIFIER=1
exec "$@"
