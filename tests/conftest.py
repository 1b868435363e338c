"""The hypothesis profile (tests/profiles.py), the tools a test needs (tests/tools.py:
skipped here without them, a failure in CI), the `vcan` marker's skip, and the shared
cache of the case runs.
"""
import os

import pytest

import profiles
import tools

profiles.load()


def vcan_required() -> bool:
    """scripts/test-vcan.sh sets this: there, a missing vcan0 or tool is a failure."""
    return os.environ.get("PPAFTC_VCAN_REQUIRED") == "1"


def pytest_configure(config):
    config.addinivalue_line("markers", "needs_tools(*names): the outside tools a test needs "
                                       "(tests/tools.py)")


def pytest_runtest_setup(item):
    """Tests marked `needs_tools` need those tools (tests/tools.py); tests marked `vcan`
    need a SocketCAN vcan0 (scripts/test-vcan.sh makes one)."""
    tools.check_item(item)
    if item.get_closest_marker("vcan") is None:
        return
    from ppaftc.hil.bus import vcan_exists
    if not vcan_exists():
        if vcan_required():
            pytest.fail("vcan0 does not exist", pytrace=False)
        pytest.skip("needs a SocketCAN vcan0 (scripts/test-vcan.sh)")


# --- one shared cache of the paper's case runs ------------------------------------

@pytest.fixture(scope="session")
def case_runs():
    """``case_runs(case, fs=1000.0, arith="float")`` -> CaseRuns of the whole case, run once per
    session and shared by every test that reads it (paper bars, fixed-point cases, ...).
    Fixed-point runs also keep every step's integers (the golden-vector recorder)."""
    from ppaftc.discrete.runner import run_scenario, scenario_report
    from ppaftc.discrete.scenario import load_case
    cache = {}

    def get(case: int, fs: float = 1000.0, arith: str = "float") -> CaseRuns:
        key = (case, fs, arith)
        if key not in cache:
            scenario = load_case(case)
            rows = []
            if arith == "fixed":
                from ppaftc.firmware.ckernel import recording_fixed
                arithmetic, rows = recording_fixed()
            else:
                from ppaftc.discrete.arithmetic import get_arithmetic
                arithmetic = get_arithmetic(arith)
            results = run_scenario(scenario, fs, arithmetic=arithmetic)
            report = scenario_report(scenario, results, fs, "discrete", case, arith)
            cache[key] = CaseRuns(scenario, results, report, _split_runs(rows))
        return cache[key]

    return get


class CaseRuns:
    def __init__(self, scenario, results, report, rows):
        self.scenario, self.results, self.report, self.rows = scenario, results, report, rows


def _split_runs(rows):
    """The recorder appends every run of a scenario; each run starts at step 0."""
    runs = []
    for row in rows:
        if row[0] == 0:
            runs.append([])
        runs[-1].append(row)
    return runs
