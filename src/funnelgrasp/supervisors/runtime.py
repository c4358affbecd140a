"""A switching policy's run-time state for ``n`` episodes: one compiled step for one or many.

:class:`PolicyRows` holds what a :class:`~.policy.SwitchingPolicy` knows of
each of ``n`` episodes (one per row): its estimator's state
(:class:`~funnelgrasp.funnels.estimate_kernel.EstimateRows`), its rule's
memory, the running controller's state
(:class:`~funnelgrasp.controllers.kernel.ControllerRows`) and its switch log.
:meth:`PolicyRows.act` is one control period of any set of rows, the same
passes for a row alone (a policy's ``predict``) or among many (the batched
runner):

1. the estimate ``ξ̂`` (:func:`~funnelgrasp.funnels.estimate_kernel.estimate_rows`);
2. the rule (:func:`~.rules.rule_rows`), and the switches it asks for (the
   new controller built by the policy, started bumplessly by
   :func:`~funnelgrasp.controllers.kernel.begin_rows` and its law's start);
3. the controllers' passes (:class:`~funnelgrasp.controllers.bank.ControllerBank`),
   each law over its rows; an agent in a controller's place acts through its
   own rows (:meth:`~funnelgrasp.rl.policy.SB3Policy.runtime`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from funnelgrasp.controllers import kernel
from funnelgrasp.controllers.bank import ControllerBank
from funnelgrasp.controllers.base import PIDController
from funnelgrasp.funnels.estimate import GraspEstimator
from funnelgrasp.funnels.estimate_kernel import (
    EstimateRows,
    confirm_touch_rows,
    estimate_rows,
    observation_columns,
)
from funnelgrasp.sim.closed_loop import Measurement
from funnelgrasp.supervisors import rules
from funnelgrasp.tasks import OBS_FORCE, OBS_Q

__all__ = ["PolicyRows", "Switch", "touch_here_rows"]

Array = npt.NDArray[np.float64]


@dataclass(frozen=True)
class Switch:
    """One switch: at ``time`` [s] from controller ``source`` to ``destination``, and why."""

    time: float
    source: str
    destination: str
    reason: str


def touch_here_rows(rows: Any, q: Array, touch_point: Array, model: Array) -> None:
    """The touch point of rows ``rows`` at the fingertip of their measured poses ``q``."""
    for j, i in enumerate(np.asarray(rows).tolist()):
        touch_point[i] = kernel.fingertip(model, float(q[j, 0]), float(q[j, 1]))


class _EstimatorRow(GraspEstimator):
    """Row ``index`` of a :class:`PolicyRows`' estimator state, as a funnel's factory reads it."""

    def __init__(self, source: GraspEstimator, rows: EstimateRows, index: int) -> None:
        self.__dict__.update(source.__dict__)
        self.rows, self.index = rows, index

    @property
    def touch_point(self) -> Array | None:
        point = self.rows.touch_point[self.index]
        return None if np.isnan(point[0]) else point.copy()

    @property
    def force(self) -> float:
        return float(self.rows.force[self.index])

    @property
    def speed(self) -> float:
        return float(self.rows.speed[self.index])


class PolicyRows:
    """The run-time state of ``policy`` for ``n`` episodes, one per row.

    Args:
        policy: The switching policy (its settings, its rule, its controllers).
        n: Rows.
    """

    def __init__(self, policy: Any, n: int) -> None:
        """Allocate; no row runs an episode yet."""
        self.policy = policy
        self.n = n
        self.choices = tuple(policy.choices())
        self.rule = policy.rule()
        self.estimator: GraspEstimator = policy.estimator_settings()
        self.estimates = EstimateRows(n)
        self.bank = ControllerBank(policy.controllers.params, n)
        self.active = np.full(n, -1, dtype=np.int64)
        self.memory = np.full((n, rules.N_RULE_MEMORY), -1.0)
        self.steps = np.zeros(n, dtype=np.int64)
        self.switches: list[list[Switch]] = [[] for _ in range(n)]
        self.control_dt = float(policy.control_dt)
        #: the laws each row ran this episode, and whether each was compiled
        self.laws_run: list[dict[str, bool]] = [{} for _ in range(n)]
        self._reasons: dict[int, str] = {}

    # -- episodes -----------------------------------------------------------------------
    def start(self, rows: npt.ArrayLike) -> None:
        """New episodes in ``rows``: time 0, nothing running, an empty log."""
        rows = np.asarray(rows, dtype=np.intp)
        self.steps[rows] = 0
        self.active[rows] = -1
        self.memory[rows] = -1.0
        self.estimates.reset(rows)
        self.bank.forget(rows)  # nothing carries over from the last episode
        for i in rows.tolist():
            self.switches[i] = []
            self.laws_run[i] = {}

    def time(self, rows: npt.ArrayLike) -> Array:
        """Each row's time [s]: steps × control period (no drift from summing)."""
        return self.steps[np.asarray(rows, dtype=np.intp)] * self.control_dt

    def active_name(self, i: int) -> str:
        """Row ``i``'s running choice (``""`` before the first)."""
        return self.choices[self.active[i]] if self.active[i] >= 0 else ""

    def switch_log(self, i: int) -> list[dict[str, float | str]]:
        """Row ``i``'s switches as JSON-ready dicts."""
        return [vars(s).copy() for s in self.switches[i]]

    def estimator_of(self, i: int) -> GraspEstimator:
        """Row ``i``'s estimator (what a funnel's factory reads: its touch point)."""
        return _EstimatorRow(self.estimator, self.estimates, i)

    @property
    def objects(self) -> list[PIDController | None]:
        """Each row's running controller."""
        return self.bank.objects

    # -- one control period -----------------------------------------------------------
    def act(self, rows: npt.ArrayLike, obs: Array) -> Array:
        """The tensions ``(k,)`` [N] of rows ``rows`` for their observations ``obs`` ``(k, m)``.

        Each row's time is its steps so far times the control period; the
        rows' steps advance by one.
        """
        rows = np.ascontiguousarray(rows, dtype=np.intp)
        obs = np.ascontiguousarray(obs, dtype=np.float64)
        t = self.time(rows)
        if self.policy.reads_estimate:
            self._estimate(rows, t, obs)
        self._decide(rows, t, obs)
        action = self.bank.act(rows, t, obs, obs[:, OBS_Q], obs[:, OBS_FORCE])
        self.steps[rows] += 1
        return action[:, 0]

    def _estimate(self, rows: npt.NDArray[np.intp], t: Array, obs: Array) -> None:
        velocity = self.bank.rows.estimate[rows, 2:4].copy()
        velocity[~self.bank.running(rows)] = np.nan  # no controller yet: speed 0
        e = self.estimates
        estimate_rows(
            rows, t, obs, observation_columns(obs.shape[1]), velocity, e.last_t,
            e.force, e.speed, e.touch_point, e.free_q, e.free_age,
            self.estimator.packed_model(), self.estimator.settings(), e.estimate,
        )  # fmt: skip

    def _decide(self, rows: npt.NDArray[np.intp], t: Array, obs: Array) -> None:
        if self.rule is not None:
            decided = rules.rule_rows(
                self.rule, rows, t, self.estimates.estimate, self.active, self.memory
            )
        else:
            decided = self._python_rule(rows, t, obs)
        switching = np.flatnonzero(decided[0] >= 0)
        if switching.size:
            self._switch(
                rows[switching], t[switching], obs[switching],
                *(column[switching] for column in decided),
            )  # fmt: skip

    def _python_rule(
        self, rows: npt.NDArray[np.intp], t: Array, obs: Array
    ) -> tuple[npt.NDArray[np.int64], ...]:
        """A policy's own Python rule (its ``decide``), row by row.

        A switch from a choice out of contact into one in contact
        (:meth:`~.policy.SwitchingPolicy.contact_choices`) confirms the
        touch, as the funnels' rule does.
        """
        out = [np.full(rows.size, -1, dtype=np.int64) for _ in range(4)]
        contact = set(self.policy.contact_choices())
        for j, i in enumerate(rows.tolist()):
            measurement = Measurement(
                obs[j : j + 1, OBS_Q].copy(), obs[j : j + 1, OBS_FORCE].copy()
            )
            estimate = self.estimates.estimate[i].copy()
            decided = self.policy.decide_row(
                float(t[j]), estimate, measurement, self.active_name(i), self, i
            )
            if decided is None:
                continue
            name, reason = decided
            out[0][j] = self.choices.index(name)
            if name in contact and self.active_name(i) not in contact:
                out[3][j] = rules.TOUCH_CONFIRM
            self._reasons[i] = reason
        return tuple(out)

    def _switch(
        self,
        rows: npt.NDArray[np.intp],
        t: Array,
        obs: Array,
        choice: npt.NDArray[np.int64],
        reason: npt.NDArray[np.int64],
        detail: npt.NDArray[np.int64],
        touch: npt.NDArray[np.int64],
    ) -> None:
        """Start the chosen controllers (bumpless), log the switches."""
        e = self.estimates
        confirm = rows[touch == rules.TOUCH_CONFIRM]
        if confirm.size:
            confirm_touch_rows(
                confirm, e.touch_point, e.free_q, e.free_age,
                float(self.estimator.history), self.estimator.packed_model(),
            )  # fmt: skip
        here = touch == rules.TOUCH_HERE
        if here.any():
            touch_here_rows(
                rows[here], obs[here][:, OBS_Q], e.touch_point, self.bank.rows.model
            )
        built = []
        for j, i in enumerate(rows.tolist()):
            source = self.active_name(i)
            to = int(choice[j])
            destination = self.choices[to]
            if self.rule is None:
                text = self._reasons.pop(i)
            else:
                text = self.policy.reason_text(
                    int(reason[j]), int(detail[j]), source, destination,
                    e.estimate[i],
                )  # fmt: skip
            self.switches[i].append(Switch(float(t[j]), source, destination, text))
            self.active[i] = to
            controller = self.policy.build_row(
                destination, obs[j], self.estimator_of(i)
            )
            self.laws_run[i][controller.law.name] = controller.law.compiled
            built.append(controller)
        self.bank.begin(rows, t, obs[:, OBS_Q], obs[:, OBS_FORCE], built)

    def describe(self, i: int) -> dict[str, Any]:
        """Which code ran row ``i``'s episode: the rule and the laws, compiled or Python."""
        laws = dict(self.laws_run[i])
        rule = (
            {"rule": self.rule.name, "compiled": self.rule.compiled}
            if self.rule is not None
            else {"rule": type(self.policy).__name__ + ".decide", "compiled": False}
        )
        compiled = rule["compiled"] and all(laws.values())
        return {"path": "compiled" if compiled else "python", **rule, "laws": laws}
