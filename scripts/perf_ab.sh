#!/usr/bin/env bash
# Interleaved A/B of the inspection pipeline: this checkout against another source tree (e.g. a git worktree of an
# older commit), on the same dataset, ROUNDS times each, one after the other (no two runs at once).
# Every run is `inspect --dataset --no-images` then `evaluate --json`; the per-stage latency medians / p95 and the
# peak RSS are printed per run, and the outputs' figures (IoU, F1, ...) are compared with the first old run.
#
# Usage: scripts/perf_ab.sh OLD_SRC DATASET [ROUNDS] [OUT]
#   git worktree add --detach /tmp/old <commit> && scripts/perf_ab.sh /tmp/old/src demo_out/dataset 2
set -euo pipefail
OLD=${1:?OLD_SRC: the src/ folder of the other tree}; DS=${2:?DATASET}; ROUNDS=${3:-2}; OUT=${4:-/tmp/perf_ab}
PY=${PY:-.venv/bin/python}
NEW=$(cd "$(dirname "$0")/.." && pwd)/src
mkdir -p "$OUT"
run() {  # run TAG SRC
  PYTHONPATH=$2 "$PY" -c "import sys; from twinspect.cli import main; sys.exit(main())" inspect --dataset "$DS" \
    --out "$OUT/pred_$1" --no-images --quiet
  PYTHONPATH=$2 "$PY" -c "import sys; from twinspect.cli import main; sys.exit(main())" evaluate --dataset "$DS" \
    --predictions "$OUT/pred_$1" --json > "$OUT/eval_$1.json"
  rm -rf "$OUT/pred_$1"
  "$PY" - "$OUT/eval_$1.json" "$1" <<'PY'
import json, sys
d = json.load(open(sys.argv[1]))
lat = {k: f"{v['median']:.1f} / {v['p95']:.1f}" for k, v in d["latency_ms"].items()}
print(sys.argv[2], "median / p95 ms:", lat, "peak RSS", d["peak_rss_mb"], "MB")
PY
}
same() {  # the figures other than timings and memory of two evaluations
  "$PY" - "$1" "$2" <<'PY'
import json, sys
def strip(x):
    if isinstance(x, dict):
        return {k: strip(v) for k, v in x.items() if k not in ("latency_ms", "peak_rss_mb", "predictions", "dataset")}
    return [strip(v) for v in x] if isinstance(x, list) else x
a, b = (strip(json.load(open(f))) for f in sys.argv[1:3])
print("figures identical" if a == b else f"figures DIFFER: compare {sys.argv[1]} {sys.argv[2]}")
PY
}
for i in $(seq "$ROUNDS"); do
  run "old_$i" "$OLD"
  run "new_$i" "$NEW"
  same "$OUT/eval_old_1.json" "$OUT/eval_new_$i.json"
done
