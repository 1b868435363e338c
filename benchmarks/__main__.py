"""``python -m benchmarks``: every benchmark figure in one run (benchmarks/cli.py)."""
import sys

from .cli import main

if __name__ == "__main__":
    sys.exit(main())
