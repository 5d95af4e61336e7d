#!/usr/bin/env bash
# Leave exactly one distribution owning cv2 in the venv: opencv-contrib-python-headless at the pyproject pin
# (cv2.ppf_match_3d is a peer of `twinspect bench pose --initial global`). ultralytics (the train extra) pulls
# opencv-python, other packages may pull opencv-python-headless; their files overlap in site-packages/cv2, so
# uninstalling them removes part of the contrib build, which is then reinstalled over the hole.
# Usage: scripts/one_opencv.sh [VENV]   (run from the repository root; default VENV=.venv)
set -euo pipefail
VENV=${1:-${VENV:-.venv}}
PIN=$(grep -o 'opencv-contrib-python-headless==[0-9.]*' pyproject.toml)
others=$("$VENV/bin/python" -m pip list --format=freeze 2>/dev/null \
  | grep -i -E '^opencv[-_](contrib[-_])?python([-_]headless)?==' \
  | grep -v -i -E '^opencv[-_]contrib[-_]python[-_]headless==' | cut -d= -f1 || true)
if [ -n "$others" ]; then
  echo "setup: removing $(echo "$others" | tr '\n' ' ')(cv2 comes from $PIN)"
  # shellcheck disable=SC2086
  "$VENV/bin/python" -m pip uninstall -q -y $others
  "$VENV/bin/python" -m pip install -q --no-deps --force-reinstall "$PIN"
elif ! "$VENV/bin/python" -m pip show -q opencv-contrib-python-headless >/dev/null 2>&1; then
  "$VENV/bin/python" -m pip install -q --no-deps "$PIN"
fi
"$VENV/bin/python" - <<'PY'
import sys
from importlib import metadata

import cv2

names = sorted({d.metadata["Name"].lower().replace("_", "-") for d in metadata.distributions()
                if (d.metadata["Name"] or "").lower().replace("_", "-").startswith("opencv")})
if names != ["opencv-contrib-python-headless"] or not hasattr(cv2, "ppf_match_3d"):
    sys.exit(f"setup: expected only opencv-contrib-python-headless to provide cv2 (with ppf_match_3d), got {names}")
print(f"setup: cv2 {cv2.__version__} from {names[0]}")
PY
