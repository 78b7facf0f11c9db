#!/usr/bin/env bash
# Installs the pinned DfM stack into .venv/ (CPU build of torch 2.13.0).
# Idempotent: a second run with unchanged requirement files only re-checks the imports.
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$(pwd)
VENV="$ROOT/.venv"
PY=${PYTHON:-python3.11}
command -v "$PY" >/dev/null 2>&1 || PY=python3
WHEELS_DIR=${DFM_WHEELS_DIR:-$ROOT/../shared/wheels}
STAMP="$VENV/.dfm-install-stamp"
REQ_FILES=(requirements/runtime.txt requirements/tests.txt requirements/openmmlab.txt setup.cfg setup.py scripts/install.sh)
HASH=$(cat "${REQ_FILES[@]}" | sha256sum | cut -d' ' -f1)

check_imports() {
  "$VENV/bin/python" - <<'PYEOF'
import mmcv, mmdet, mmdet3d, mmengine, torch
from mmcv.ops import box_iou_rotated  # noqa: F401  (needs the compiled ops)
import dfm  # noqa: F401
print(f'torch {torch.__version__}, mmengine {mmengine.__version__}, mmcv {mmcv.__version__}, '
      f'mmdet {mmdet.__version__}, mmdet3d {mmdet3d.__version__}: ok')
PYEOF
}

if [ -f "$STAMP" ] && [ "$(cat "$STAMP")" = "$HASH" ] && check_imports; then
  echo "install: .venv is up to date"
  exit 0
fi

[ -x "$VENV/bin/python" ] || "$PY" -m venv "$VENV"
PIP=("$VENV/bin/python" -m pip install --disable-pip-version-check -q)
# torch 2.13 requires setuptools >= 77 (mmcv's source build needs < 70: see below).
SETUPTOOLS=setuptools==80.9.0
"${PIP[@]}" "$SETUPTOOLS" wheel
"${PIP[@]}" torch==2.13.0
"${PIP[@]}" -r requirements/runtime.txt -r requirements/tests.txt

if ! "$VENV/bin/python" -c "import mmcv, mmcv._ext; assert mmcv.__version__ == '2.1.0'" 2>/dev/null; then
  WHEEL=$(ls "$WHEELS_DIR"/mmcv-2.1.0-cp311-cp311-linux_x86_64.whl 2>/dev/null | head -n1 || true)
  TORCH_VERSION=$("$VENV/bin/python" -c "import torch; print(torch.__version__)")
  if [ -n "$WHEEL" ] && [ "$TORCH_VERSION" = "2.13.0+cpu" ]; then
    echo "install: mmcv 2.1.0 from the wheel cache $WHEEL"
    "${PIP[@]}" --no-deps "$WHEEL"
  else
    echo "install: building mmcv 2.1.0 with its ops from source (about 11 minutes on 2 cores)"
    # mmcv's setup.py imports pkg_resources and needs torch at build time: build it
    # without isolation under setuptools < 70, then restore torch's setuptools.
    BUILD_DIR=$(mktemp -d)
    "${PIP[@]}" "setuptools==69.5.1" ninja
    MMCV_WITH_OPS=1 FORCE_CUDA=0 MAX_JOBS=${MAX_JOBS:-2} \
      "$VENV/bin/python" -m pip wheel -q --no-deps --no-build-isolation mmcv==2.1.0 -w "$BUILD_DIR"
    "${PIP[@]}" "$SETUPTOOLS"
    "${PIP[@]}" --no-deps "$BUILD_DIR"/mmcv-2.1.0-*.whl
    rm -rf "$BUILD_DIR"
  fi
fi

"${PIP[@]}" --no-deps -r requirements/openmmlab.txt
"${PIP[@]}" --no-deps --no-build-isolation -e .
check_imports
echo "$HASH" > "$STAMP"
