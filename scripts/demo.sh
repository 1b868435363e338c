#!/usr/bin/env bash
# Fresh machine -> the main job: case 1 of the paper as a two-process
# hardware-in-the-loop run over CAN (python-can).  The plant emulator and the
# controller run as separate processes on a loopback CAN hub (127.0.0.1, no
# root, no vcan needed), in lockstep, and the run is recorded.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup-venv.sh
mkdir -p out
.venv/bin/ppaftc hil run --case 1 --mode lockstep --out out "$@"
echo "CAN logs out/hil-case1-run*.asc, results out/hil-case1.json, plot out/hil-case1.png"
