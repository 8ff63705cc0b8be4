#!/usr/bin/env bash
# The quick Table 4 grid (`kedro run --pipelines=train --env quick`: 25 runs x 2000 epochs) trained twice, one
# after the other: with the local runner, then on a 2-worker Dask LocalCluster (`train.runner=dask`). It runs in a
# fresh copy of the project (its own data/ and mlflow.db, the copy's own code, reuse=false) and logs the wall times,
# the load averages before and after, and whether both runs gave the same metrics.
# Usage: scripts/bench_grid_runners.sh <copy folder> [log file] [runners: "local dask" (default), "dask", ...]
# (a long run: under nohup setsid ... &).
set -euo pipefail
src=$(cd "$(dirname "$0")/.." && pwd)
dest=${1:?usage: scripts/bench_grid_runners.sh <copy folder> [log file]}
log=${2:-$dest/bench_grid_runners.log}
runners=${3:-local dask}
[ -e "$dest" ] && { echo "$dest exists: give a new folder" >&2; exit 2; }
mkdir -p "$dest"
(cd "$src" && git ls-files -co --exclude-standard -z | xargs -0 cp --parents -t "$dest")
cd "$dest"
export PYTHONPATH="$dest/src" KEDRO_DISABLE_TELEMETRY=true DO_NOT_TRACK=1
note() { echo "$(date -u +%FT%TZ) $*" | tee -a "$log"; }
timed() {  # timed <label> <kedro run args...>
  local label=$1; shift
  note "$label: start; load $(cut -d' ' -f1-3 /proc/loadavg)"
  local start; start=$(date +%s.%N)
  kedro run "$@" >"$dest/$label.out" 2>&1 || { note "$label: FAILED, see $dest/$label.out"; exit 1; }
  note "$label: seconds=$(echo "$(date +%s.%N) - $start" | bc); load $(cut -d' ' -f1-3 /proc/loadavg)"
  ps -eo pcpu,etimes,args --sort=-pcpu | head -6 >>"$log"
}
note "copy of $src at $(git -C "$src" rev-parse --short HEAD) (with its uncommitted changes) in $dest; $(nproc) cores"
timed simulate --pipelines=simulate
timed smoke_dask --pipelines=train --params "train.epochs=2,train.grid.set=[Set02],train.grid.arch=[XS],train.runner=dask"
declare -A params=([local]="reuse=false" [dask]="reuse=false,train.runner=dask,train.dask.workers=2")
for runner in $runners; do
  timed "$runner" --pipelines=train --env quick --params "${params[$runner]}"
  cp data/07_model_output/train/results.csv "results_$runner.csv"
done
[ -f results_local.csv ] && [ -f results_dask.csv ] || exit 0
python - <<'PY' | tee -a "$log"
import pandas as pd
a, b = (pd.read_csv(f).set_index("run_name").sort_index() for f in ("results_local.csv", "results_dask.csv"))
cols = ["test_acc", "test_ME", "test_MXE", "best_epoch", "best_val_acc", "best_val_loss"]
print(f"runs={len(a)} same_metrics={a[cols].equals(b[cols])}")
PY
