"""What an evaluation records of one episode: its outcome, its cause, its metrics.

One place for the record that :func:`~funnelgrasp.experiments.evaluate.run_episode`
(one episode on the single env) and :func:`~funnelgrasp.experiments.batch.run_batch`
(many at once) both write, so that the two cannot drift apart.
"""

from __future__ import annotations

from typing import Any

__all__ = ["STEADY_WINDOW", "episode_cause", "episode_record"]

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
    }
