#!/bin/bash
# Submits N citymesh workers to Slurm as one job array and prints the Slurm job id.
#
#   deploy/slurm/submit-workers.sh --server http://head:8080 --token-file ~/.citymesh-worker-token \
#       --workers 8 [--bin /opt/citymesh/bin/citymesh-worker] [--worker-args "--scratch /tmp/cm"] \
#       [-- extra sbatch flags, e.g. --partition=cpu --time=12:00:00 --mem=16G]
#
# The token is read from a file (mode 600) and passed in the environment, never on a command line.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"

usage() { sed -n '2,8p' "$0" | sed 's/^# \{0,1\}//' >&2; exit 2; }
server="" token_file="" workers="" bin="" worker_args="" output=""
while [ $# -gt 0 ]; do
  case "$1" in
    --server) server="$2"; shift 2 ;;
    --token-file) token_file="$2"; shift 2 ;;
    --workers) workers="$2"; shift 2 ;;
    --bin) bin="$2"; shift 2 ;;
    --worker-args) worker_args="$2"; shift 2 ;;
    --output) output="$2"; shift 2 ;;
    --) shift; break ;;
    -h|--help) usage ;;
    *) echo "submit-workers: unknown option $1" >&2; usage ;;
  esac
done
[ -n "$server" ] || { echo "submit-workers: --server URL is required" >&2; exit 2; }
[ -n "$token_file" ] || { echo "submit-workers: --token-file FILE is required" >&2; exit 2; }
[ -r "$token_file" ] || { echo "submit-workers: cannot read --token-file $token_file" >&2; exit 2; }
[[ "$workers" =~ ^[1-9][0-9]*$ ]] || { echo "submit-workers: --workers must be a positive integer" >&2; exit 2; }
command -v sbatch >/dev/null || { echo "submit-workers: sbatch not found (install slurm-client)" >&2; exit 1; }

export CITYMESH_SERVER="$server"
CITYMESH_WORKER_TOKEN="$(tr -d ' \n' <"$token_file")"
export CITYMESH_WORKER_TOKEN
[ -n "$bin" ] && export CITYMESH_WORKER_BIN="$bin"
[ -n "$worker_args" ] && export CITYMESH_WORKER_ARGS="$worker_args"
out_flag=()
[ -n "$output" ] && out_flag=(--output="$output")
exec sbatch --parsable --array="0-$((workers - 1))" "${out_flag[@]}" "$@" "$here/citymesh-workers.sbatch"
