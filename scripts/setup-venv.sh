#!/usr/bin/env bash
# Create .venv (once) and install the project with its test extras into it (dev, and
# distributed for the campaign tests on a dask LocalCluster).
# Everything the project needs comes from PyPI (and Debian for the optional
# ARM compiler, see scripts/test.sh); nothing is downloaded at run time.
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-python3}
if ! "$PYTHON" -c 'import sys; sys.exit(sys.version_info < (3, 11))' 2>/dev/null; then
    echo "ppaftc needs Python >= 3.11 (found: $("$PYTHON" --version 2>&1))" >&2
    exit 2
fi
if [ ! -x .venv/bin/python ]; then
    "$PYTHON" -m venv .venv
fi
.venv/bin/python -m pip install --quiet --upgrade pip
.venv/bin/python -m pip install --quiet -e '.[dev,distributed]'
