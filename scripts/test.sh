#!/usr/bin/env bash
# The test command: installs everything into .venv on first use, then runs the suite.
source "$(dirname "$0")/env.sh" "$(cd "$(dirname "$0")/.." && pwd)/requirements-test.txt"
exec python -m pytest test "$@"
