"""Figure generation runs end to end and writes every figure it can."""
import pytest
from clitools import assert_rendered_png

from ppaftc.discrete.figures import FIGURES, make_figures


@pytest.mark.slow
def test_figures_are_written(tmp_path):
    paths = make_figures(tmp_path / "figs", fs_hz=1000.0, show_progress=False, duration_s=0.5)
    names = {p.name for p in paths}
    assert len(paths) >= len(FIGURES)
    assert {"fig3_observer.png", "fig4_initial_conditions.png", "fig10_funnels.png"} <= names
    for p in paths:
        assert_rendered_png(p)
