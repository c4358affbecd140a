"""Where a study's independent pieces of work run: here, in a local process pool, or on Ray.

A study (an evaluation's episodes, a comparison's cells, a sweep's ``K_od``
values, the funnels' domains, the runs of a training sweep) splits into
:class:`Work`: a picklable function and its arguments, whose result does not
depend on where or after what it runs (each piece is seeded by its own
arguments). A :class:`Backend` runs a list of them and hands each result to
the caller, in the caller's process, as it finishes, so that the caller writes
it (an interruption keeps what finished) and counts it (a progress bar that
advances across workers). The caller puts the results back in their order:
the numbers are the same on every backend.

- :class:`LocalBackend`: in this process (``jobs=1``), or a pool of ``jobs``
  processes on this machine;
- :class:`RayBackend`: the tasks of a Ray cluster (``address``) or of a Ray
  started here for the run (the ``ray`` extra). A task whose worker is lost
  (the process killed, the node gone) is run again, up to ``max_retries``
  times; an error the work itself raises is not retried.

On Ctrl-C (or when ``stop`` says so) no new work starts; the local pool lets
the pieces that are running finish and hands them over, Ray's running tasks
are cancelled; then :class:`KeyboardInterrupt` is raised.
"""

from __future__ import annotations

import contextlib
import math
import multiprocessing
import signal
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass
from typing import Any, Protocol

__all__ = [
    "BACKENDS",
    "RAY_EXTRA",
    "Backend",
    "LocalBackend",
    "RayBackend",
    "Work",
    "chunks",
    "make_backend",
    "run_in_order",
]

#: the ``--backend`` choices
BACKENDS = ("local", "ray")
#: what a command says when ``--backend ray`` is asked without Ray installed
RAY_EXTRA = "--backend ray needs the ray extra: pip install 'funnelgrasp[ray]'"
#: a task that lost its worker runs again this many times at most
MAX_RETRIES = 3


@dataclass(frozen=True)
class Work:
    """One piece of a study: ``function(*args)``, picklable for another process.

    Attributes:
        function: A module-level function (so that it pickles by name).
        args: Its arguments.
        size: How much of the study it is, in the progress bar's unit
            (episodes, starts, runs).
    """

    function: Callable[..., Any]
    args: tuple[Any, ...] = ()
    size: int = 1


#: called in the caller's process with a piece's index in the list and its result
Done = Callable[[int, Any], None]


class Backend(Protocol):
    """Runs :class:`Work` somewhere and hands each result back as it finishes."""

    #: ``"local"`` or ``"ray"``
    name: str
    #: how many pieces run at once (processes, or the cluster's CPUs)
    workers: int
    #: whether the work runs in the caller's process (objects need not pickle)
    in_process: bool

    def run(
        self,
        work: Sequence[Work],
        done: Done,
        stop: Callable[[], bool] | None = None,
    ) -> None:
        """Run every piece; ``done(index, result)`` here as each ends, in any order.

        Raises:
            KeyboardInterrupt: On Ctrl-C, or once ``stop()`` is true, after
                handing over what finished.
        """

    def describe(self) -> dict[str, Any]:
        """What a result records of where it ran."""

    def close(self) -> None:
        """Release the processes or the Ray connection this backend started."""


def _ignore_sigint() -> None:
    """A pool worker's start: Ctrl-C goes to the parent, which stops the workers."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _call(function: Callable[..., Any], *args: Any) -> Any:
    """Run one piece (the function every remote task runs)."""
    return function(*args)


class LocalBackend:
    """This process (``jobs=1``) or a pool of ``jobs`` processes on this machine.

    Args:
        jobs: Processes; ``1`` runs the work here, one piece after another.
    """

    name = "local"

    def __init__(self, jobs: int = 1) -> None:
        """Check ``jobs``; the pool starts with the first :meth:`run`."""
        if jobs < 1:
            raise ValueError(f"jobs must be at least 1, got {jobs!r}")
        self.workers = jobs
        self.in_process = jobs == 1

    def describe(self) -> dict[str, Any]:
        """``{"name": "local", "workers": jobs}``."""
        return {"name": self.name, "workers": self.workers}

    def run(
        self,
        work: Sequence[Work],
        done: Done,
        stop: Callable[[], bool] | None = None,
    ) -> None:
        """Run the pieces here, or on the pool (see :meth:`Backend.run`)."""
        if self.in_process:
            for index, piece in enumerate(work):
                if stop is not None and stop():
                    raise KeyboardInterrupt
                done(index, piece.function(*piece.args))
            return
        context = multiprocessing.get_context()
        with ProcessPoolExecutor(
            min(self.workers, max(1, len(work))),
            mp_context=context,
            initializer=_ignore_sigint,
        ) as pool:
            futures: dict[Future, int] = {
                pool.submit(_call, piece.function, *piece.args): index
                for index, piece in enumerate(work)
            }
            pending = set(futures)
            try:
                while pending:
                    if stop is not None and stop():
                        raise KeyboardInterrupt
                    finished, pending = wait(
                        pending, timeout=0.5, return_when=FIRST_COMPLETED
                    )
                    for future in sorted(finished, key=futures.__getitem__):
                        done(futures[future], future.result())
            except BaseException as error:
                for future in pending:
                    future.cancel()  # those not started yet
                if isinstance(error, KeyboardInterrupt):  # keep what is running
                    running = [f for f in pending if not f.cancelled()]
                    for future in sorted(running, key=futures.__getitem__):
                        with contextlib.suppress(Exception):
                            done(futures[future], future.result())
                raise

    def close(self) -> None:
        """Nothing to release (each :meth:`run`'s pool ends with it)."""


def _import_ray() -> Any:
    try:
        import ray
    except ImportError:
        raise ImportError(RAY_EXTRA) from None
    return ray


class RayBackend:
    """The tasks of a Ray cluster, or of a Ray started here for the run.

    Args:
        address: The cluster's address (``"auto"``: the one ``ray start``
            started on this machine, or ``RAY_ADDRESS``; ``"HOST:6379"``;
            ``"ray://HOST:10001"``); ``None``: the Ray this process already
            joined, else a Ray started here for the run.
        num_cpus: CPUs of a Ray started here (all of the machine's if ``None``).
        max_retries: Times a task whose worker is lost runs again.

    Raises:
        ImportError: If Ray is not installed (:data:`RAY_EXTRA`).
    """

    name = "ray"
    in_process = False

    def __init__(
        self,
        address: str | None = None,
        num_cpus: int | None = None,
        max_retries: int = MAX_RETRIES,
    ) -> None:
        """Join or start Ray."""
        ray = _import_ray()
        self.address = address
        self._started = False
        if not ray.is_initialized():
            options: dict[str, Any] = {"logging_level": "WARNING"}
            if address is None:  # "local": a new Ray here, whatever else runs
                options.update(include_dashboard=False, num_cpus=num_cpus)
            ray.init(address=address or "local", **options)
            self._started = True
        self.workers = max(1, int(ray.cluster_resources().get("CPU", 1)))
        self._task = ray.remote(num_cpus=1, max_retries=max_retries)(_call)

    def describe(self) -> dict[str, Any]:
        """``{"name": "ray", "workers": the cluster's CPUs, "address": ...}``."""
        return {"name": self.name, "workers": self.workers, "address": self.address}

    def run(
        self,
        work: Sequence[Work],
        done: Done,
        stop: Callable[[], bool] | None = None,
    ) -> None:
        """Run the pieces as Ray tasks (see :meth:`Backend.run`)."""
        ray = _import_ray()
        refs = {
            self._task.remote(piece.function, *piece.args): index
            for index, piece in enumerate(work)
        }
        pending = list(refs)
        try:
            while pending:
                if stop is not None and stop():
                    raise KeyboardInterrupt
                finished, pending = ray.wait(pending, num_returns=1, timeout=0.5)
                for ref in finished:
                    try:
                        result = ray.get(ref)
                    except ray.exceptions.RayTaskError as error:
                        raise error.cause from None  # the work's own error
                    done(refs[ref], result)
        except BaseException:
            for ref in pending:
                with contextlib.suppress(Exception):
                    ray.cancel(ref, force=True)
            raise

    def close(self) -> None:
        """Shut down the Ray this backend started (a cluster it joined goes on)."""
        if self._started:
            _import_ray().shutdown()
            self._started = False


def make_backend(
    name: str = "local", address: str | None = None, jobs: int = 1
) -> Backend:
    """The backend ``name`` (one of :data:`BACKENDS`).

    Args:
        name: ``"local"`` or ``"ray"``.
        address: For ``ray``: the cluster's address; only with ``ray``.
        jobs: For ``local``: the processes (``1``: this one).

    Raises:
        ValueError: If ``name`` is not a backend, or ``address`` is given
            without ``ray``.
        ImportError: If ``ray`` is asked and Ray is not installed.
    """
    if name not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {name!r}")
    if name == "local":
        if address is not None:
            raise ValueError(
                f"--address is a Ray cluster's: it needs --backend ray, got "
                f"--address {address!r} with --backend local"
            )
        return LocalBackend(jobs)
    return RayBackend(address)


def chunks(
    items: Sequence[Any],
    backend: Backend,
    most: int = 20,
    batch: int | None = None,
    spread: bool = True,
) -> list[list[Any]]:
    """``items`` cut into consecutive pieces for ``backend``.

    Work that runs one item after another: one item a piece for a local
    backend (each piece is cheap to hand to a process here, and an
    interruption loses at most the items running); on Ray about four pieces
    per worker, at most ``most`` items each, so that each task is worth its
    start and the progress bar still moves. Work that runs ``batch`` items at
    once (the batched episodes): pieces of at most ``batch``, and with
    ``spread`` at least one per worker (without it, as few pieces as the
    batch allows: for work of many such parts, which keep the workers busy
    between them, a batch's steps cost the same for few fingers as for many).
    """
    if batch is not None:
        workers = backend.workers if spread else 1
        size = max(1, min(batch, math.ceil(len(items) / workers)))
    elif backend.name == "local":
        size = 1
    else:
        size = max(1, min(most, math.ceil(len(items) / (4 * backend.workers))))
    return [list(items[i : i + size]) for i in range(0, len(items), size)]


def run_in_order(
    backend: Backend,
    work: Sequence[Work],
    each: Done | None = None,
    stop: Callable[[], bool] | None = None,
) -> list[Any]:
    """Every piece's result, in the order of ``work``; ``each(index, result)`` as each ends."""
    results: list[Any] = [None] * len(work)

    def done(index: int, result: Any) -> None:
        results[index] = result
        if each is not None:
            each(index, result)

    backend.run(work, done, stop)
    return results
