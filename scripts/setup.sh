#!/usr/bin/env bash
# Create the project's virtual environment and install twinspect into it (used by `make demo` / `make test`).
# Installs the Debian libraries the wheels need (open3d: libusb-1.0; pyrender: OSMesa; moderngl: EGL/Mesa)
# when running as root, otherwise says which are missing.
set -euo pipefail
VENV=${VENV:-.venv}
EXTRAS=${EXTRAS:-dev,pyrender}
PYTHON=${PYTHON:-python3}

have_lib() { ldconfig -p 2>/dev/null | grep -q "$1"; }
need=()
have_lib libusb-1.0.so.0 || need+=(libusb-1.0-0)
have_lib libOSMesa.so || need+=(libosmesa6)
have_lib libEGL.so.1 || need+=(libegl1 libegl-mesa0)
[ -e /usr/lib/x86_64-linux-gnu/dri/swrast_dri.so ] || [ -e /usr/lib/aarch64-linux-gnu/dri/swrast_dri.so ] \
  || ls /usr/lib/*/dri/*swrast* >/dev/null 2>&1 || need+=(libgl1-mesa-dri)
# the report test opens the HTML report in Debian's headless Chromium (never a downloaded browser)
command -v chromium >/dev/null || [ "${TWINSPECT_NO_BROWSER:-0}" = 1 ] || need+=(chromium)
if ((${#need[@]})); then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    echo "setup: installing system libraries: ${need[*]}"
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${need[@]}" >/dev/null
  else
    echo "setup: please install these system packages first: ${need[*]}" >&2
    exit 1
  fi
fi

if [ ! -x "$VENV/bin/python" ]; then
  echo "setup: creating $VENV"
  "$PYTHON" -m venv "$VENV"
fi
"$VENV/bin/python" -m pip install -q --upgrade pip
echo "setup: installing twinspect[$EXTRAS] into $VENV"
"$VENV/bin/python" -m pip install -q -e ".[$EXTRAS]"
if [[ ",$EXTRAS," == *",pyrender,"* ]]; then
  # pyrender pins PyOpenGL 3.1.0, whose OSMesa support is broken; 3.1.10 works (the pin is only a warning).
  "$VENV/bin/python" -m pip install -q "PyOpenGL==3.1.10" 2>&1 | grep -v "dependency conflicts\|requires PyOpenGL\|resolver" || true
fi
# exactly one opencv distribution provides cv2 (the contrib build; ultralytics pulls opencv-python)
bash scripts/one_opencv.sh "$VENV"
touch "$VENV/.installed"
