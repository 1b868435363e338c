"""What the command-line tests share."""
import select
import time

import pytest

from ppaftc.discrete.cli import main


def assert_refused_in_one_line(capsys, argv: list[str], fragment: str, code: int = 2) -> str:
    """``ppaftc ARGV`` exits ``code`` (2: bad input) with one line on stderr that
    contains ``fragment`` and no traceback (parse errors exit through SystemExit, later
    ones return the code); that line."""
    with pytest.raises(SystemExit) as info:
        raise SystemExit(main(argv))
    assert info.value.code == code
    err = capsys.readouterr().err
    assert fragment in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err
    return err.strip()


def assert_rendered_png(path, min_drawn: float = 0.06) -> None:
    """``path`` decodes as a PNG and at least ``min_drawn`` of its pixels are not the
    white background: curves were drawn, not only axes and a grid (an empty
    four-panel figure of this project's size is 3.8 % drawn, its figures 8-18 %)."""
    from matplotlib import image
    pixels = image.imread(str(path))[..., :3]
    drawn = float((pixels.min(axis=-1) < 0.95).mean())
    assert pixels.shape[0] > 300 and pixels.shape[1] > 300, pixels.shape
    assert drawn >= min_drawn, f"{path}: only {drawn:.1%} of the pixels are drawn"



def wait_for_line(stream, fragment: str, timeout: float = 60.0) -> str:
    """The first line of a child's pipe ``stream`` holding ``fragment``, read while the
    child runs: an event to wait for, with a generous bound, instead of a sleep."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        ready, _, _ = select.select([stream], [], [], 0.5)
        if ready:
            line = stream.readline()
            if fragment in line:
                return line
            if not line:
                break
    raise AssertionError(f"no line with {fragment!r}")
