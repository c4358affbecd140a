"""Progress bars: on a terminal only, off with --no-progress, a line for a compile."""

from __future__ import annotations

import io

import numba
import numpy as np
import pytest

from funnelgrasp import progress


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def _terminal(monkeypatch) -> _Terminal:
    """stderr as a terminal, progress not turned off (set in the test itself:
    pytest puts its own capture back between a fixture and the test)."""
    screen = _Terminal()
    monkeypatch.setattr("sys.stderr", screen)
    monkeypatch.delenv(progress.ENV_VAR, raising=False)
    return screen


def test_a_bar_shows_a_rate_and_the_time_left_on_a_terminal(monkeypatch) -> None:
    terminal = _terminal(monkeypatch)
    with progress.bar(4, "evaluate", "episode") as shown:
        for _ in range(4):
            shown.update(1)
    text = terminal.getvalue()
    assert "evaluate" in text
    assert "4/4" in text
    assert "episode/s" in text or "s/episode" in text  # the rate
    assert "<" in text  # elapsed<left


def test_a_terminal_that_reports_no_size_still_shows_the_bar(monkeypatch) -> None:
    """A pty without a size reports 0 x 0: tqdm would read -1 rows and show nothing."""
    import os

    class _Sizeless(_Terminal):
        def fileno(self) -> int:
            return 2

    terminal = _Sizeless()
    monkeypatch.setattr("sys.stderr", terminal)
    monkeypatch.delenv(progress.ENV_VAR, raising=False)
    monkeypatch.setattr(os, "get_terminal_size", lambda *a: os.terminal_size((0, 0)))
    monkeypatch.delenv("COLUMNS", raising=False)
    monkeypatch.delenv("LINES", raising=False)
    with progress.bar(3, "compare", "episode") as shown:
        shown.update(3)
    assert "3/3" in terminal.getvalue()


def test_no_bar_when_stderr_is_not_a_terminal(monkeypatch) -> None:
    screen = io.StringIO()
    monkeypatch.setattr("sys.stderr", screen)
    monkeypatch.delenv(progress.ENV_VAR, raising=False)
    with progress.bar(2, "compare", "episode") as shown:
        shown.update(2)
    assert screen.getvalue() == ""


def test_no_progress_turns_it_off_for_the_workers_too(monkeypatch) -> None:
    from funnelgrasp.cli import main

    terminal = _terminal(monkeypatch)
    monkeypatch.setenv(progress.ENV_VAR, "1")  # restored after the test
    # a command that stops at once: its mistake found after the flags are read
    with pytest.raises(SystemExit):
        main(["evaluate", "--no-progress", "--episodes", "0"])
    import os

    assert os.environ[progress.ENV_VAR] == "0"  # what worker processes inherit
    with progress.bar(2, "compare", "episode") as shown:
        shown.update(2)
    assert "compare" not in terminal.getvalue()


def test_a_compile_gets_one_line(monkeypatch) -> None:
    terminal = _terminal(monkeypatch)
    progress.stop_announcing()  # another test's main() may have started it
    progress.announce_compiles()
    try:

        @numba.njit  # not cached: compiled here
        def twice(x):
            return 2.0 * x

        assert twice(np.float64(1.5)) == 3.0
        assert twice(np.int64(2)) == 4  # a second compile: no second line
    finally:
        progress.stop_announcing()
    assert terminal.getvalue().count("compiling the simulation kernels") == 1


def test_fig2_counts_every_control_period_it_simulates() -> None:
    from funnelgrasp.experiments.fig2 import Fig2Config, fig2_periods, run_fig2

    config = Fig2Config(rate=1000.0, duration=0.2, move=0.1)
    counted = []
    run_fig2(config, progress=counted.append)
    assert sum(counted) == fig2_periods(config) == 400  # two methods x 200 periods
    assert max(counted) <= 2  # every hundredth of a 200-period run
