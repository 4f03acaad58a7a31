#!/bin/bash
# One citymesh-worker per array element; the server stays the queue and the record.
#
#   export CITYMESH_SERVER=http://head:8080
#   export CITYMESH_WORKER_TOKEN=$(citymesh-server token create --data DATA --tenant T --worker)
#   sbatch --array=0-7 deploy/slurm/citymesh-workers.sbatch        # 8 workers
#
# or deploy/slurm/submit-workers.sh (reads the token from a file, so it never reaches argv).
# sbatch exports the submitting shell's environment (--export=ALL, the default), so the server
# URL and the token reach the job without appearing in `scontrol show job`.
#
# Optional environment:
#   CITYMESH_WORKER_BIN    citymesh-worker on the nodes (default: citymesh-worker on PATH)
#   CITYMESH_WORKER_SLOTS  tasks at once (default: the job's --cpus-per-task)
#   CITYMESH_WORKER_ARGS   extra flags, e.g. "--scratch /local/scratch --enable-test-stages"
# The address-space limit of each stage follows the job's memory (--mem) unless
# CITYMESH_WORKER_ARGS sets --memory-limit.
#SBATCH --job-name=citymesh-worker
#SBATCH --ntasks=1
#SBATCH --cpus-per-task=2
#SBATCH --output=citymesh-worker-%A_%a.out
set -euo pipefail

: "${CITYMESH_SERVER:?set CITYMESH_SERVER to the server URL, e.g. http://head:8080}"
: "${CITYMESH_WORKER_TOKEN:?set CITYMESH_WORKER_TOKEN (citymesh-server token create --worker)}"
worker="${CITYMESH_WORKER_BIN:-citymesh-worker}"
slots="${CITYMESH_WORKER_SLOTS:-${SLURM_CPUS_PER_TASK:-1}}"
read -r -a extra <<<"${CITYMESH_WORKER_ARGS:-}"

limit=()
if [[ " ${CITYMESH_WORKER_ARGS:-} " != *" --memory-limit"* && -n "${SLURM_MEM_PER_NODE:-}" ]]; then
  # SLURM_MEM_PER_NODE is in MiB; each stage process gets the job's memory split by slots.
  limit=(--memory-limit "$((SLURM_MEM_PER_NODE * 1024 * 1024 / slots))")
fi

echo "citymesh-workers: job ${SLURM_JOB_ID:-?} element ${SLURM_ARRAY_TASK_ID:-0} on $(hostname)," \
     "server ${CITYMESH_SERVER}, ${slots} slots" >&2
# exec: Slurm's SIGTERM (scancel, time limit) reaches the worker, which stops leasing and hands
# back what it cannot finish within --drain-seconds.
exec "$worker" --server "$CITYMESH_SERVER" --slots "$slots" "${limit[@]}" "${extra[@]}"
