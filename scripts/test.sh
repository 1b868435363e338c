#!/usr/bin/env bash
# Fresh machine -> full test suite.  Usage: scripts/test.sh [pytest args]
# scripts/test.sh -m 'not slow' runs the fast tier; the slow tier adds the long runs
# and the larger share of some property tests' examples (tests/profiles.py).
# PPAFTC_HYPOTHESIS_PROFILE=thorough selects the larger property-test profile.
# With CI=true (or PPAFTC_TOOLS_REQUIRED=1) a test whose tool is missing fails
# instead of skipping (tests/tools.py).
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup-venv.sh
.venv/bin/python tests/tools.py     # one line: the outside tools missing here, if any
exec .venv/bin/python -m pytest "$@"
