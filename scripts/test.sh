#!/usr/bin/env bash
# Fresh machine -> full test suite.  Usage: scripts/test.sh [pytest args]
# PPAFTC_HYPOTHESIS_PROFILE=thorough selects the larger property-test profile.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup-venv.sh
exec .venv/bin/python -m pytest "$@"
