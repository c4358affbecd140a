"""What the runner records of one episode: its outcome, its cause, its metrics.

The metrics are accumulated as the episode runs by one compiled pass over the
running fingers (:class:`EpisodeMetrics`, :func:`metrics_step`), the same for
one episode or many, and :func:`episode_record` is the one record every
evaluation writes.
"""

from __future__ import annotations

import math
from typing import Any

import numba
import numpy as np
import numpy.typing as npt

__all__ = [
    "STEADY_WINDOW",
    "EpisodeMetrics",
    "episode_cause",
    "episode_record",
    "metrics_step",
]

#: [s] the window of the steady force error
STEADY_WINDOW = 0.2


def episode_cause(reason: str, phase: str, active: str = "") -> str:
    """Why an episode ended, in words: the env's reason, the task's phase, the controller running.

    ``"success"``; otherwise e.g. ``"impact in approach (approach running)"``
    or ``"out of time in stabilize (preshape running)"``: the phase the task
    was in and, for a switching controller, the controller that ran last.
    """
    if reason == "success":
        return reason
    what = "out of time" if reason == "truncated" else reason.replace("_", " ")
    cause = f"{what} in {phase}"
    return f"{cause} ({active} running)" if active else cause


def episode_record(
    *,
    seed: int,
    termination_reason: str,
    phase: str,
    active: str,
    duration: float,
    time_to_contact: float | None,
    peak_force: float,
    force_reference: float,
    steady_force_error: float | None,
    manipulation_error: float | None,
    control_effort: float,
    switches: list[dict[str, Any]],
    pushes: list[dict[str, Any]],
    path: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """One episode's record (``evaluate.json``'s ``per_episode`` entry).

    Args:
        seed: The reset's seed.
        termination_reason: The env's reason, ``""`` if the episode was truncated.
        phase: The task's phase at the end (``"free"`` for the free task).
        active: The switching controller that ran last (``""`` for others).
        duration: The episode's time [s].
        time_to_contact: When the true force first exceeded the touch force [s].
        peak_force: The largest true force [N].
        force_reference: The task's ``F_ref`` [N].
        steady_force_error: The mean ``|F − F_ref|`` over the stabilize
            phase's last :data:`STEADY_WINDOW` [N].
        manipulation_error: ``|s − s*|`` at the end [m], tasks that manipulate.
        control_effort: ``∑ (a / a_max)² · control_dt`` [s].
        switches: The switch log.
        pushes: The pushes.
        path: Which code ran the episode (the runner's
            :meth:`~funnelgrasp.runner.episodes.PolicyPath.as_dict`).
    """
    reason = termination_reason or "truncated"
    return {
        "seed": seed,
        "success": bool(reason == "success"),
        "termination_reason": reason,
        "cause": episode_cause(reason, phase, active),
        "duration": duration,
        "time_to_contact": time_to_contact,
        "force_overshoot": peak_force - force_reference if peak_force > 0 else None,
        "steady_force_error": steady_force_error,
        "manipulation_error": manipulation_error,
        "control_effort": control_effort,
        "switches": switches,
        "pushes": pushes,
        "path": path or {},
    }


@numba.njit(cache=True)
def metrics_step(
    running,
    force,
    time,
    applied,
    phase,
    touch_force,
    bound,
    control_dt,
    stabilize,
    contact_at,
    peak,
    effort,
    force_reference,
    errors,
    count,
):
    """After a step: every running episode's metrics, in place.

    The first true touch's time (``contact_at``, NaN before), the peak force,
    the control effort ``∑ (a / a_max)² dt`` and, in the phase ``stabilize``
    (``-1``: a task without phases), ``|F − F_ref|`` into each row of the ring
    ``errors`` (``count`` written so far).
    """
    window = errors.shape[1]
    for i in range(running.size):
        if not running[i]:
            continue
        value = force[i]
        if math.isnan(contact_at[i]) and value > touch_force:
            contact_at[i] = time[i]
        peak[i] = max(peak[i], value)
        share = 0.0
        for k in range(applied.shape[1]):
            scaled = np.float64(applied[i, k]) / bound
            share += scaled * scaled
        effort[i] += share * control_dt
        if stabilize >= 0 and phase[i] == stabilize:
            errors[i, count[i] % window] = abs(value - force_reference[i])
            count[i] += 1


class EpisodeMetrics:
    """The metrics of ``n`` episodes (one per finger), accumulated step by step.

    Args:
        n: Fingers.
        window: Samples of the steady force error's window.
    """

    def __init__(self, n: int, window: int) -> None:
        """Allocate."""
        self.force_reference = np.zeros(n)
        self.target = np.zeros(n)
        self.contact_at = np.full(n, np.nan)
        self.peak = np.zeros(n)
        self.effort = np.zeros(n)
        self.window = window
        self.stabilize_errors = np.zeros((n, window))  # a ring of the newest
        self.stabilize_count = np.zeros(n, dtype=np.int64)

    def reset(self, rows: npt.ArrayLike, force_reference: Any, target: Any) -> None:
        """New episodes in ``rows`` with their references ``F_ref`` [N] and ``s*`` [m]."""
        self.force_reference[rows] = force_reference
        self.target[rows] = target
        self.contact_at[rows] = np.nan
        self.peak[rows] = 0.0
        self.effort[rows] = 0.0
        self.stabilize_count[rows] = 0

    def steady_error(self, i: int) -> float | None:
        """Episode ``i``'s mean ``|F − F_ref|`` over its window (``None``: never stabilised)."""
        count = int(self.stabilize_count[i])
        if count == 0:
            return None
        kept = min(count, self.window)
        order = np.arange(count - kept, count) % self.window  # oldest first
        return float(np.mean(self.stabilize_errors[i, order]))
