#!/usr/bin/env bash
# The main job: installs everything into .venv on first use, then runs the
# Acrobot study through the three nodes (lockstep, on an isolated ROS domain),
# once with the paper's law and once with tvlqr, records each run as a rosbag2
# bag (MCAP) and analyses both bags side by side: summary table on stdout,
# metrics.json and figures under the output directory.
set -euo pipefail
out="${1:-runs/main-$(date +%Y%m%d-%H%M%S)}"
case "$out" in /*) ;; *) out="$PWD/$out" ;; esac
set --  # env.sh reads its own arguments
source "$(dirname "$0")/env.sh"
uaman run config/acrobot.yaml --out "$out/paper"
uaman run config/acrobot_tvlqr.yaml --out "$out/tvlqr"
uaman analyze "$out/paper/bag" "$out/tvlqr/bag" --out "$out/analysis"
echo "bags: $out/paper/bag $out/tvlqr/bag; figures and metrics.json: $out/analysis/"
