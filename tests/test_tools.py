"""tests/tools.py: a test whose tool is missing is skipped here and fails in CI."""
import pytest

import tools


class _Item:
    def __init__(self, *names):
        self.marks = [tools.needs(*names).mark]

    def iter_markers(self, name):
        return [m for m in self.marks if m.name == name]


@pytest.fixture
def absent_tool(monkeypatch):
    monkeypatch.setitem(tools.CHECKS, "absent", lambda: "absent-tool (apt-get install absent)")
    tools.missing.cache_clear()
    yield "absent"
    tools.missing.cache_clear()


@pytest.mark.parametrize("env, outcome", [
    ({"CI": "true"}, pytest.fail.Exception),
    ({"PPAFTC_TOOLS_REQUIRED": "1"}, pytest.fail.Exception),
    ({"CI": "true", "PPAFTC_TOOLS_REQUIRED": "0"}, pytest.skip.Exception),
    ({}, pytest.skip.Exception)])
def test_a_missing_tool_fails_in_ci_and_skips_elsewhere(monkeypatch, absent_tool, env, outcome):
    for name in ("CI", "PPAFTC_TOOLS_REQUIRED"):
        monkeypatch.delenv(name, raising=False)
    for name, value in env.items():
        monkeypatch.setenv(name, value)
    with pytest.raises(outcome, match="absent-tool"):
        tools.check_item(_Item(absent_tool))


def test_a_present_tool_lets_the_test_run(monkeypatch):
    monkeypatch.setitem(tools.CHECKS, "present", lambda: None)
    monkeypatch.setenv("CI", "true")
    tools.missing.cache_clear()
    tools.check_item(_Item("present"))          # neither skips nor fails
    tools.missing.cache_clear()


def test_an_unknown_tool_name_is_an_error_at_collection():
    with pytest.raises(ValueError, match="unknown tool"):
        tools.needs("no-such-tool")


def test_the_summary_names_each_missing_tool_on_one_line(monkeypatch, absent_tool):
    monkeypatch.delenv("CI", raising=False)
    monkeypatch.delenv("PPAFTC_TOOLS_REQUIRED", raising=False)
    line = tools.summary()
    assert "\n" not in line and "absent: absent-tool" in line and "skipped" in line
