"""Controllers for many episodes at once: rows of controllers, each started by a controller object.

A :class:`ControllerBank` is what a switching policy's run-time state and the
domain measurement keep of their episodes' controllers: one
:class:`~.kernel.ControllerRows` for all of them, and for each row the
controller object it was started from (its law, its gains, its references:
any :class:`~.base.PIDController`, a user's included). :meth:`~ControllerBank.act`
is one control period of any set of rows: :mod:`.kernel`'s passes, each law
over its own rows; a controller whose action comes from elsewhere (a trained
agent, :attr:`~.kernel.Law.external`) acts through the run-time rows it offers
(:meth:`~.base.PIDController.external_rows`).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from funnelgrasp.controllers import kernel
from funnelgrasp.controllers.base import PIDController
from funnelgrasp.controllers.estimators import OBSERVER_DT
from funnelgrasp.plant import FingerParams, pack_plant_params
from funnelgrasp.sim.closed_loop import Measurement

__all__ = ["ControllerBank", "by_law"]

Array = npt.NDArray[np.float64]


def by_law(items: list[Any]) -> dict[kernel.Law, list[int]]:
    """The positions of ``items`` (laws, or controllers with a ``law``) grouped by law."""
    groups: dict[kernel.Law, list[int]] = {}
    for j, item in enumerate(items):
        law = item if isinstance(item, kernel.Law) else item.law
        groups.setdefault(law, []).append(j)
    return groups


class ControllerBank:
    """``n`` rows of controllers of one finger.

    Args:
        params: The finger every row's controller knows.
        n: Rows.
    """

    def __init__(self, params: FingerParams, n: int) -> None:
        """Allocate; no row runs a controller yet."""
        self.params = params
        self.n = n
        self.rows = kernel.ControllerRows(
            n, pack_plant_params(params)[None, :], kernel.pack_model(params)
        )
        self.objects: list[PIDController | None] = [None] * n
        #: each row's law, as an index into :attr:`laws` (-1: none)
        self.law_index = np.full(n, -1, dtype=np.int64)
        self.laws: list[kernel.Law] = []  # the laws the rows have run
        self._external: dict[Any, Any] = {}  # an agent's own rows, by the agent

    def forget(self, rows: npt.ArrayLike) -> None:
        """Rows ``rows`` run nothing: nothing carries over into their next start."""
        rows = np.asarray(rows, dtype=np.intp)
        self.law_index[rows] = -1
        for i in rows.tolist():
            self.rows.law[i] = ""
            self.objects[i] = None

    def _law_of(self, law: kernel.Law) -> int:
        for k, known in enumerate(self.laws):
            if known is law:
                return k
        self.laws.append(law)
        return len(self.laws) - 1

    def running(self, rows: npt.ArrayLike) -> npt.NDArray[np.bool_]:
        """Which of ``rows`` run a controller."""
        return self.law_index[np.asarray(rows, dtype=np.intp)] >= 0

    def _groups(self, rows: npt.NDArray[np.intp]) -> list[tuple[kernel.Law, Any]]:
        """Rows' positions grouped by their law: ``[(law, positions)]``."""
        index = self.law_index[rows]
        return [
            (self.laws[k], np.flatnonzero(index == k))
            for k in range(len(self.laws))
            if (index == k).any()
        ]

    def begin(
        self,
        rows: npt.NDArray[np.intp],
        t: Array,
        q: Array,
        force: Array,
        built: list[PIDController],
        previous: Array | None = None,
    ) -> None:
        """Rows ``rows`` start the controllers ``built`` at ``t``: bumpless from what they ran.

        Args:
            rows: The rows ``(k,)``.
            t: Their times [s] ``(k,)``.
            q: Their measured angles ``(k, 2)`` [rad].
            force: Their measured forces ``(k,)`` [N].
            built: The controller each starts (its law, gains and references).
            previous: What each hands over (:meth:`~.kernel.ControllerRows.previous`'s
                layout); the rows' own running controllers if ``None``.
        """
        c = self.rows
        q = np.ascontiguousarray(q, dtype=np.float64)
        force = np.ascontiguousarray(force, dtype=np.float64)
        if previous is None:
            previous = c.previous(rows)
        for j, i in enumerate(rows.tolist()):
            if built[j].params != self.params:
                raise ValueError(
                    "every controller of a bank must know the bank's finger "
                    f"(params {self.params}), got {built[j].params}"
                )
            c.settings[i] = built[j].settings()
            c.law[i] = built[j].law.name
            self.objects[i] = built[j]
            self.law_index[i] = self._law_of(built[j].law)
        kernel.begin_rows(
            rows, t, q, force, previous, c.settings, c.estimate, c.last_q,
            c.last_t, c.torque, c.contact_torque, c.force, c.integrator, c.model,
        )  # fmt: skip
        for law, members in by_law(built).items():
            if law.external:
                self._start_external(rows[members], previous[members], built, members)
                continue
            references = np.ascontiguousarray(
                [
                    built[j].references(Measurement(q[j : j + 1], force[j : j + 1]))[0]
                    for j in members
                ]
            )
            kernel.law_start_rows(
                law, rows[members], t[members], q[members], references, c
            )

    def _start_external(
        self,
        rows: npt.NDArray[np.intp],
        previous: Array,
        built: list[PIDController],
        members: list[int],
    ) -> None:
        """Agents taking over: the tension held carries over (their own rows start from it)."""
        c = self.rows
        for k, i in enumerate(rows.tolist()):
            controller = built[members[k]]
            tension = np.nan
            if previous[k, 0] == kernel.MODE_TENDON:
                c.torque[i] = previous[k, 5:7]
                tension = float(
                    kernel.tendon_tension(previous[k, 5], previous[k, 6], c.model)
                )
            self._external_rows(controller).start(np.array([i]), np.array([tension]))

    def _external_rows(self, controller: PIDController) -> Any:
        key = controller.external_key()
        rows = self._external.get(key)
        if rows is None:
            rows = self._external[key] = controller.external_rows(self.n)
        return rows

    def act(
        self, rows: npt.NDArray[np.intp], t: Array, obs: Array, q: Array, force: Array
    ) -> Array:
        """The actions ``(k, 2)`` of rows ``rows`` (tension in column 0, or joint torques).

        Args:
            rows: The rows ``(k,)`` (each runs a controller).
            t: Their times [s].
            obs: Their observations ``(k, m)`` (what an agent reads).
            q: Their measured angles ``(k, 2)`` [rad].
            force: Their measured forces ``(k,)`` [N].
        """
        c = self.rows
        if not self.running(rows).all():  # not an assert: -O too
            raise RuntimeError("a row runs no controller: begin it first")
        q = np.ascontiguousarray(q, dtype=np.float64)
        force = np.ascontiguousarray(force, dtype=np.float64)
        span = np.empty(rows.size)
        kernel.advance_rows(
            rows, t, q, force, c.settings, c.estimate, c.last_q, c.last_t,
            c.torque, c.contact_torque, c.force, c.plant, c.model, OBSERVER_DT,
            span,
        )  # fmt: skip
        outputs = np.empty((rows.size, 4))
        action = np.zeros((rows.size, 2))
        designed = np.ones(rows.size, dtype=bool)
        for law, members in self._groups(rows):
            if law.external:
                designed[members] = False
                action[members, 0] = self._external_act(rows[members], obs[members])
                continue
            outputs[members] = kernel.law_rows(
                law, rows[members], t[members], q[members], c
            )
        picked = np.flatnonzero(designed)
        if picked.size:
            out = np.empty((picked.size, 2))
            kernel.finish_rows(
                rows[picked], q[picked], span[picked], outputs[picked], c.settings,
                c.torque, c.integrator, c.model, out,
            )  # fmt: skip
            action[picked] = out
        return action

    def _external_act(self, rows: npt.NDArray[np.intp], obs: Array) -> Array:
        """The agents' tensions ``(k,)`` [N] for rows ``rows``; their torque is what acts."""
        c = self.rows
        tension = np.empty(rows.size)
        groups: dict[Any, list[int]] = {}
        for j, i in enumerate(rows.tolist()):
            groups.setdefault(self.objects[i].external_key(), []).append(j)
        for members in groups.values():
            controller = self.objects[int(rows[members[0]])]
            tension[members] = self._external_rows(controller).act(
                rows[members], np.asarray(obs[members], dtype=np.float32)
            )
        c.torque[rows, 0] = tension * c.model[kernel.M_TENDON_P]
        c.torque[rows, 1] = tension * c.model[kernel.M_TENDON_D]
        return tension

    def laws(self, i: int) -> dict[str, bool]:
        """Row ``i``'s running law and whether it is compiled."""
        controller = self.objects[i]
        return (
            {} if controller is None else {controller.law.name: controller.law.compiled}
        )
