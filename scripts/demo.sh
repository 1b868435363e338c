#!/usr/bin/env bash
# Fresh machine -> the main job: case 1 of the paper at 1 kHz, with a plot.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup-venv.sh
mkdir -p out
.venv/bin/ppaftc simulate --case 1 --fs 1000 --plot out/case1.png "$@"
echo "plot written to out/case1.png"
