# Sourced by the other scripts: make sure .venv exists with the project installed, then activate it.
# Torch is installed first and pinned to the CPU build that lies on this machine's disk
# (`torch==2.13.0`); the project itself only asks for torch>=2.0, so pip keeps it.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
PY="${PYTHON:-python3}"
STAMP=".venv/.pie-navsim-installed"
if [ ! -x .venv/bin/python ]; then
  echo "[setup] creating .venv with $($PY --version)"
  "$PY" -m venv .venv
fi
# Reinstall when pyproject.toml changed since the last install.
if [ ! -f "$STAMP" ] || [ pyproject.toml -nt "$STAMP" ]; then
  echo "[setup] installing torch==2.13.0 (CPU) and pie-navsim[dev] into .venv"
  .venv/bin/python -m pip install -q --upgrade pip
  .venv/bin/python -m pip install -q "torch==2.13.0"
  .venv/bin/python -m pip install -q -e ".[dev,ray]"
  touch "$STAMP"
fi
# shellcheck disable=SC1091
source .venv/bin/activate
