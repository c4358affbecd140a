"""Progress on long work: a tqdm bar on a terminal, nothing anywhere else.

A bar shows up only when stderr is a terminal and progress is not turned off
(``--no-progress`` on the command line, which sets ``FUNNELGRASP_PROGRESS=0``
so that worker processes stay quiet too). Output piped to a file or read by a
notebook or CI stays clean. The first compile of the numba kernels (a cold
cache, tens of seconds) gets a line of its own, under the same rule.
"""

from __future__ import annotations

import os
import shutil
import sys
from typing import Any

__all__ = [
    "ENV_VAR",
    "announce_compiles",
    "bar",
    "disable",
    "enabled",
    "stop_announcing",
]

#: ``0`` turns every bar off (``--no-progress`` sets it; worker processes inherit it)
ENV_VAR = "FUNNELGRASP_PROGRESS"


def enabled() -> bool:
    """Whether a bar would show: stderr is a terminal and progress is not off."""
    if os.environ.get(ENV_VAR, "1").strip() in ("0", ""):
        return False
    return bool(getattr(sys.stderr, "isatty", lambda: False)())


def disable() -> None:
    """Turn progress off, in this process and in the workers it starts."""
    os.environ[ENV_VAR] = "0"


def bar(
    total: float, desc: str, unit: str, show: bool = True, initial: float = 0
) -> Any:
    """A tqdm bar over ``total`` ``unit``s (a rate and the time left), silent unless :func:`enabled`.

    Use it as a context manager and call ``update(n)``; ``show=False`` for a
    caller that counts the work in its own bar; ``initial``: the work already
    done (a resumed run).
    """
    from tqdm import tqdm

    # a terminal that reports no size (a pty without one) gets 80 columns and 24
    # rows (shutil's fallback): tqdm reads 0 x 0 as -1 rows and shows nothing
    size = shutil.get_terminal_size()
    return tqdm(
        total=total,
        initial=initial,
        desc=desc,
        unit=unit,
        disable=not (show and enabled()),
        file=sys.stderr,
        ncols=size.columns,
        nrows=size.lines,
        smoothing=0.1,
    )


_compile_listener: Any = None


def announce_compiles() -> None:
    """Print one line when numba starts compiling a kernel (once per process).

    Numba's ``numba:compile`` event fires only for a real compile, not for a
    kernel loaded from its cache, so a warm run prints nothing.
    """
    global _compile_listener
    if _compile_listener is not None:
        return
    from numba.core import event

    class _CompileNotice(event.Listener):
        said = False

        def on_start(self, event: Any) -> None:
            if not self.said and enabled():
                self.said = True
                from tqdm import tqdm

                tqdm.write(
                    "compiling the simulation kernels (once: numba caches them "
                    "for later runs; about half a minute)",
                    file=sys.stderr,
                )

        def on_end(self, event: Any) -> None:
            pass

    _compile_listener = _CompileNotice()
    event.register("numba:compile", _compile_listener)


def stop_announcing() -> None:
    """Undo :func:`announce_compiles` (a later call announces afresh)."""
    global _compile_listener
    if _compile_listener is not None:
        from numba.core import event

        event.unregister("numba:compile", _compile_listener)
        _compile_listener = None
