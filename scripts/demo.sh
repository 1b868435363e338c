#!/usr/bin/env bash
# Fresh machine -> the main job: case 1 of the paper as a two-process
# hardware-in-the-loop run over CAN (python-can).  The plant emulator and the
# controller run as separate processes on a loopback CAN hub (127.0.0.1, no
# root, no vcan needed), in lockstep, and the run is recorded.  The drive is a
# physical one (docs/drive.md): a 24 V H-bridge, a 4096-count encoder and a
# one-sample computation delay.  Flags given to this script are passed on to
# `ppaftc hil run` and win; the paper's ideal actuator is
# `.venv/bin/ppaftc hil run --case 1 --out out`.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup-venv.sh
mkdir -p out
.venv/bin/ppaftc hil run --case 1 --mode lockstep --out out \
    --voltage-limit 24 --encoder-cpr 4096 --delay-samples 1 "$@"
echo "CAN logs out/hil-case1-run*.asc, results out/hil-case1.json, plot out/hil-case1.png"
