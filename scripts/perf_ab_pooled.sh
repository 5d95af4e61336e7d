#!/usr/bin/env bash
# Interleaved A/B of the inspection pipeline's per-frame latency, pooled over many short alternating runs (robust
# when the machine's speed drifts during the measurement): `inspect --dataset --no-images` of this checkout and of
# another source tree, alternating ROUNDS times on the same dataset (a subset of a dataset's scenes keeps each run
# short). Prints each round's carried / first-frame medians and ratios, then the medians over all rounds' frames.
#
# Usage: scripts/perf_ab_pooled.sh OLD_SRC DATASET [ROUNDS] [OUT]
#   git worktree add --detach /tmp/old <commit> && scripts/perf_ab_pooled.sh /tmp/old/src demo_out/dataset 5
set -euo pipefail
OLD=${1:?OLD_SRC: the src/ folder of the other tree}; DS=${2:?DATASET}; ROUNDS=${3:-5}; OUT=${4:-/tmp/perf_ab_pooled}
PY=${PY:-.venv/bin/python}
NEW=$(cd "$(dirname "$0")/.." && pwd)/src
mkdir -p "$OUT"
for i in $(seq "$ROUNDS"); do
  for tag in old new; do
    src=$OLD; [ "$tag" = new ] && src=$NEW
    rm -rf "$OUT/pred_${tag}_$i"
    PYTHONPATH=$src "$PY" -c "import sys; from twinspect.cli import main; sys.exit(main())" inspect --dataset "$DS" \
      --out "$OUT/pred_${tag}_$i" --no-images --quiet
  done
done
"$PY" - "$OUT" "$ROUNDS" <<'PY'
import glob, json, sys
import numpy as np
out, rounds = sys.argv[1], int(sys.argv[2])
pool: dict = {}
for i in range(1, rounds + 1):
    row = {}
    for tag in ("old", "new"):
        t: dict = {}
        for f in glob.glob(f"{out}/pred_{tag}_{i}/scenes/*/results/*.json"):
            d = json.load(open(f))
            t.setdefault(d["pose_source"], []).append(d["timings_ms"]["total"])
        for k, v in t.items():
            pool.setdefault((tag, k), []).extend(v)
        row[tag] = {k: float(np.median(v)) for k, v in t.items()}
    print("round", i, {k: {"old_ms": round(row["old"][k], 1), "new_ms": round(v, 1), "ratio": round(row["old"][k] / v, 2)}
                       for k, v in row["new"].items() if k in row["old"]})
for k in sorted({k for _, k in pool}):
    if ("old", k) in pool and ("new", k) in pool:
        o, n = float(np.median(pool[("old", k)])), float(np.median(pool[("new", k)]))
        print("pooled", k, {"old_ms": round(o, 1), "new_ms": round(n, 1), "ratio": round(o / n, 2),
                            "frames": len(pool[("new", k)])})
PY
