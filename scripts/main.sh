#!/usr/bin/env bash
# The main job: installs everything into .venv on first use, then runs both of
# the paper's studies offline and writes metrics and figures under runs/.
source "$(dirname "$0")/env.sh"
out="${1:-runs/main}"
uaman simulate config/acrobot.yaml --out "$out/acrobot"
uaman simulate config/planar.yaml --out "$out/planar"
echo "figures and metrics.json under $out/"
