#!/usr/bin/env bash
# Run the test suite on the software stack of a stock NAVSIM install (navsim v1/v2 requirements.txt):
# Python 3.9, torch 2.0.1, pytorch-lightning 2.2.1, hydra-core 1.2.0, numpy 1.23.4, opencv-python 4.9.0.80,
# Shapely >= 2.0, scipy, ray; matplotlib / Pillow / tqdm stand in for what nuplan-devkit brings along.
# The package goes in with --no-deps, the way docs recommend for a NAVSIM environment (it would otherwise add
# opencv-python-headless beside NAVSIM's opencv-python: two distributions owning one `cv2` folder).
#
# Not part of `.ci/run`: torch 2.0.1 from PyPI is a CUDA build (about 2.5 GB with its nvidia-* wheels) and the
# suite runs about 10 minutes on 2 cores. Needs a python3.9 (set PYTHON39, or have python3.9 on PATH / in pyenv).
#   bash scripts/test_navsim_stack.sh            # creates .venv-navsim once, then runs pytest -n 2
#   bash scripts/test_navsim_stack.sh -k pdm     # extra arguments go to pytest
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
VENV="${NAVSIM_STACK_VENV:-.venv-navsim}"
PY="${PYTHON39:-}"
is_py39() { "$1" -c 'import sys; assert sys.version_info[:2] == (3, 9)' >/dev/null 2>&1; }
if [ -z "$PY" ]; then  # a pyenv shim may exist without the version behind it: try each candidate
  for candidate in python3.9 "${PYENV_ROOT:-$HOME/.pyenv}/versions/3.9"*/bin/python3.9; do
    if is_py39 "$candidate"; then PY="$candidate"; break; fi
  done
fi
if [ -z "$PY" ] || ! is_py39 "$PY"; then
  echo "[navsim-stack] needs a Python 3.9 interpreter (NAVSIM's); set PYTHON39=/path/to/python3.9" >&2
  exit 2
fi
STAMP="$VENV/.navsim-stack-installed"
if [ ! -f "$STAMP" ]; then
  echo "[navsim-stack] creating $VENV with $("$PY" --version) and NAVSIM's pinned requirements"
  "$PY" -m venv "$VENV"
  "$VENV/bin/python" -m pip install -q --upgrade pip
  "$VENV/bin/python" -m pip install -q "torch==2.0.1" "numpy==1.23.4" "pytorch-lightning==2.2.1" \
      "hydra-core==1.2.0" "opencv-python==4.9.0.80" "shapely>=2.0.0" scipy ray matplotlib pillow tqdm pyyaml \
      pyquaternion "pytest<9" pytest-xdist
  "$VENV/bin/python" -m pip install -q --no-deps -e .
  touch "$STAMP"
fi
"$VENV/bin/python" - <<'EOF'
import sys, torch, numpy, pytorch_lightning, hydra, shapely, scipy, cv2
print(f"[navsim-stack] python {sys.version.split()[0]} torch {torch.__version__} lightning {pytorch_lightning.__version__} "
      f"hydra {hydra.__version__} numpy {numpy.__version__} shapely {shapely.__version__} scipy {scipy.__version__} "
      f"cv2 {cv2.__version__}")
EOF
exec "$VENV/bin/python" -m pytest -q -n 2 -p no:cacheprovider "$@"
