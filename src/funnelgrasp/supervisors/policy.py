"""Sampled controllers as policies: SB3's ``predict`` and a switch log.

:class:`SwitchingPolicy` is what every hybrid controller here shares: it reads
the environment's observation (measured ``q``, measured fingertip force,
``F_ref``, ``s*``), keeps the time, runs one sampled controller
(:mod:`funnelgrasp.controllers`) at a time, logs every switch with its time,
from, to and reason, and offers Stable-Baselines3's
``predict(obs, state, episode_start, deterministic)`` so that it is evaluated
exactly like a policy.

A policy says *when* to switch in one of two ways:

- a compiled rule (:meth:`SwitchingPolicy.rule`, a :class:`~.rules.Rule`):
  the fast path, the same for one episode and for the batched runner's many;
- its :meth:`SwitchingPolicy.decide` hook in Python, asked for one episode at
  a time (a user's state machine: it runs row by row, and the records say so).

Its state for one or many episodes is a :class:`~.runtime.PolicyRows`; the
policy's own ``predict`` runs its own (one row, or as many as the observations
it is given), the batched runner one of its own (:meth:`SwitchingPolicy.runtime`).
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np
import numpy.typing as npt

from funnelgrasp.controllers.base import PIDController
from funnelgrasp.controllers.grasp import GraspControllers
from funnelgrasp.funnels.estimate import GraspEstimator
from funnelgrasp.sim.closed_loop import Measurement
from funnelgrasp.supervisors import rules
from funnelgrasp.supervisors.runtime import PolicyRows, Switch

__all__ = ["Switch", "SwitchingPolicy"]

Array = npt.NDArray[np.float64]


class SwitchingPolicy:
    """One sampled controller at a time, switched by a rule, with SB3's ``predict``.

    A subclass gives its choices (:meth:`choices`), builds the controller of
    a choice (:meth:`build`), and decides by a compiled :meth:`rule` or by
    overriding :meth:`decide`.

    Args:
        controllers: The grasp's controllers.
        control_dt: The environment's control period [s].
    """

    #: whether the rule reads the estimate ``ξ̂`` (a timetable reads the clock only)
    reads_estimate = True

    def __init__(
        self, controllers: GraspControllers | None = None, control_dt: float = 1e-3
    ) -> None:
        """Start without an episode (the first ``predict`` begins one)."""
        if not (control_dt > 0):
            raise ValueError(f"control_dt must be positive [s], got {control_dt!r}")
        self.controllers = controllers or GraspControllers()
        self.control_dt = float(control_dt)
        if any("_decide" in vars(base) for base in type(self).__mro__):
            warnings.warn(
                f"{type(self).__name__}._decide is deprecated: override "
                "decide(t, estimate, measurement, active) instead (it is asked with "
                "the episode's time and running controller; _decide keeps working "
                "for one release)",
                DeprecationWarning,
                stacklevel=2,
            )
        self._own: PolicyRows | None = None
        self._started = False
        self._lent: tuple[str, float, Array | None] | None = None

    # -- what a policy says -------------------------------------------------------
    def choices(self) -> tuple[str, ...]:
        """What the rule picks among (the grasp's controllers by default)."""
        return rules.APPROACH_CHOICES

    def contact_choices(self) -> tuple[str, ...]:
        """The choices that run in contact.

        A switch into one from one out of contact confirms the touch (where
        the contact began: the manipulation's travel is counted from there).
        """
        return ("hold", "stabilize", "manipulate")

    def rule(self) -> rules.Rule | None:
        """The compiled switching rule; ``None``: :meth:`decide` is asked, in Python."""
        return None

    def decide(
        self, t: float, estimate: Array | None, measurement: Measurement, active: str
    ) -> tuple[str, str] | None:
        """The switching rule in Python: ``(choice, reason)`` now, or ``None`` to keep on.

        Override it for a state machine of your own (it runs one episode at a
        time, and the records say so); the built-in policies have a compiled
        :meth:`rule` instead.

        Args:
            t: The episode's time [s].
            estimate: The estimate ``ξ̂`` (:data:`~funnelgrasp.funnels.FEATURES`).
            measurement: The measured joint angles and force.
            active: The running choice (``""`` before the first).
        """
        raise NotImplementedError(
            f"{type(self).__name__} must give a compiled rule() or override decide()"
        )

    def decide_row(
        self,
        t: float,
        estimate: Array,
        measurement: Measurement,
        active: str,
        rows: PolicyRows,
        i: int,
    ) -> tuple[str, str] | None:
        """:meth:`decide` for row ``i`` of ``rows`` (an old ``_decide`` with the row's state lent)."""
        old = getattr(self, "_decide", None)
        if old is None:
            return self.decide(t, estimate, measurement, active)
        self._lent = (active, t, rows.estimator_of(i).touch_point)
        try:
            choice = old(estimate, measurement)
            touch_point = self._lent[2]
        finally:
            self._lent = None
        if touch_point is not None:
            rows.estimates.touch_point[i] = touch_point
        return choice

    @property
    def touch_point(self) -> Array | None:
        """Where the episode's touch began [m] (``None`` before one)."""
        if self._lent is not None:
            return self._lent[2]
        if self._own is None:
            return None
        return self._own.estimator_of(0).touch_point

    @touch_point.setter
    def touch_point(self, value: Array | None) -> None:  # an old _decide sets it
        if self._lent is None:
            raise AttributeError("touch_point is set by the rule's touch action")
        self._lent = (self._lent[0], self._lent[1], value)

    def reason_text(
        self, reason: int, detail: int, source: str, destination: str, estimate: Array
    ) -> str:
        """A compiled rule's reason code in words (for the switch log)."""
        return _REASONS.get(reason, f"reason {reason}")

    def estimator_settings(self) -> GraspEstimator:
        """The estimator whose settings form the estimate (the default one)."""
        return GraspEstimator(self.controllers.params)

    def build(
        self, name: str, obs: Array, touch_point: Array | None = None
    ) -> PIDController:
        """A fresh controller ``name`` (preshape, close, stabilize, hold, manipulate) for ``obs``.

        Raises:
            ValueError: For another name.
        """
        return self.controllers.build(name, obs, touch_point)

    def build_row(
        self, name: str, obs: Array, estimator: GraspEstimator
    ) -> PIDController:
        """The controller of choice ``name`` for an episode with this estimator."""
        return self.build(name, obs, estimator.touch_point)

    # -- the run time -------------------------------------------------------------------
    def runtime(self, n: int) -> PolicyRows:
        """A fresh run-time state of this policy for ``n`` episodes (the batched runner's)."""
        return PolicyRows(self, n)

    def own_runtime(self) -> PolicyRows:
        """The run-time state :meth:`predict` runs for one episode (what :attr:`switches` shows)."""
        if self._own is None or self._own.n != 1:
            self._own = self.runtime(1)
        self._started = True
        return self._own

    def compiled_path(self) -> tuple[list[str], dict[str, bool]]:
        """What runs row by row in Python (the rule, a law), and the laws of the choices.

        Each choice's controller is built once from an empty observation
        (a factory that cannot build from it is judged when it runs); an
        agent in a controller's place acts through its own rows and is not
        counted as slow.
        """
        rule = self.rule()
        slow = (
            []
            if rule is not None and rule.compiled
            else [f"{type(self).__name__}'s rule"]
        )
        laws: dict[str, bool] = {}
        probe = np.zeros(16)
        estimator = self.estimator_settings()
        for name in self.choices():
            try:
                law = self.build_row(name, probe, estimator).law
            except (TypeError, ValueError, AttributeError, IndexError):
                continue
            laws[law.name] = law.compiled
            if not (law.compiled or law.external):
                slow.append(f"law {law.name!r}")
        return slow, laws

    def reset(self) -> None:
        """Forget the episode: the next ``predict`` starts a new one."""
        self._started = False

    def predict(
        self,
        observation: npt.ArrayLike,
        state: Any = None,
        episode_start: npt.ArrayLike | None = None,
        deterministic: bool = True,
    ) -> tuple[npt.NDArray[np.float32], Any]:
        """The tension for one observation ``(m,)`` (or rows ``(k, m)``), SB3's ``predict``.

        ``episode_start`` true (or the first call after :meth:`reset`) begins
        an episode: time 0, an empty switch log (per row for rows). ``state``
        is passed through; ``deterministic`` is ignored (the controllers are
        deterministic).

        Returns:
            ``(action (1,) float32 [N], state)``, or ``(k, 1)`` for rows.
        """
        obs = np.asarray(observation, dtype=np.float64)
        single = obs.ndim == 1
        rows_obs = obs[None] if single else obs
        if rows_obs.ndim != 2 or rows_obs.shape[1] < 5:
            raise ValueError(
                f"observation must be one env's observation (8,) or (10,), or rows "
                f"of them, got {obs.shape}"
            )
        k = rows_obs.shape[0]
        if self._own is None or self._own.n != k:
            self._own, self._started = self.runtime(k), False
        starts = np.zeros(k, dtype=bool)
        if episode_start is not None:
            starts |= np.broadcast_to(np.asarray(episode_start, dtype=bool), (k,))
        if not self._started:
            starts[:] = True
            self._started = True
        index = np.arange(k)
        if starts.any():
            self._own.start(index[starts])
        action = self._own.act(index, rows_obs).astype(np.float32)
        return (action.reshape(1) if single else action[:, None]), state

    # -- what the single episode shows (row 0 of the policy's own state) ---------
    @property
    def active(self) -> str:
        """The running choice of the episode ``predict`` runs (``""`` before one)."""
        if self._lent is not None:
            return self._lent[0]
        return "" if self._own is None else self._own.active_name(0)

    @property
    def time(self) -> float:
        """The episode's time at its last sample [s]."""
        if self._lent is not None:
            return self._lent[1]
        if self._own is None or self._own.steps[0] == 0:
            return 0.0
        return float((self._own.steps[0] - 1) * self.control_dt)

    @property
    def switches(self) -> list[Switch]:
        """The switches of the current episode."""
        return [] if self._own is None else list(self._own.switches[0])

    @property
    def controller(self) -> PIDController | None:
        """The running controller (``None`` before the first)."""
        return None if self._own is None else self._own.objects[0]

    @property
    def estimate(self) -> Array:
        """The estimate ``ξ̂`` at the last sample."""
        if self._own is None:
            return np.zeros(11)
        return self._own.estimates.estimate[0].copy()

    def switch_log(self) -> list[dict[str, float | str]]:
        """The switches of the current episode as JSON-ready dicts."""
        return [] if self._own is None else self._own.switch_log(0)

    def path(self) -> dict[str, Any]:
        """Which code ran the current episode (the rule and the laws, compiled or Python)."""
        return {} if self._own is None else self._own.describe(0)


_REASONS = {
    rules.REASON_START: "start",
    rules.REASON_TIMETABLE: "timetable",
    rules.REASON_TOUCH: "touch measured",
    rules.REASON_CONFIRMED: "the task confirms the touch",
    rules.REASON_MANIPULATE: "the task asks for manipulation",
}
