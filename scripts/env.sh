# Sourced by the other scripts: make .venv (once) with everything uaman needs.
# Usage: source scripts/env.sh [requirements file]
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="${UAMAN_VENV:-$ROOT/.venv}"
REQ="${1:-$ROOT/requirements.txt}"
PY="${PYTHON:-python3}"
if [ ! -x "$VENV/bin/python" ]; then
  "$PY" -m venv "$VENV"
fi
CONSTRAINTS="$ROOT/constraints.txt"  # the versions CI ran
stamp="$VENV/.uaman-$(basename "$REQ")-$(cat "$REQ" "$ROOT/requirements.txt" "$ROOT/setup.py" "$CONSTRAINTS" | sha1sum | cut -c1-12)"
if [ ! -f "$stamp" ]; then
  "$VENV/bin/pip" install --quiet --upgrade pip
  "$VENV/bin/pip" install --quiet -r "$REQ" -c "$CONSTRAINTS"
  "$VENV/bin/pip" install --quiet --no-deps -e "$ROOT"
  touch "$stamp"
fi
export PATH="$VENV/bin:$PATH"
export AMENT_PREFIX_PATH="$VENV${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
export MPLBACKEND=Agg
cd "$ROOT"
