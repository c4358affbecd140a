"""From a joint-space design to what the finger can do: one tendon that only pulls.

The paper designs joint torques ``τ ∈ R²`` as if both joints had motors. The
finger has one tendon, so only ``τ = J_aᵀ F_a`` with ``0 ≤ F_a ≤ F_max`` is
physical. :class:`TendonActuation` is the one mapping every controller uses in
``action_mode="tendon"``:

- a joint-torque design ``τ`` becomes ``F_a = clip(J_a τ / |J_a|², 0, F_max)``,
  the tension whose torque is closest to ``τ`` (least squares);
- without contact the only rest poses are ``q* = q_rest + K⁻¹ J_aᵀ F_a``, a
  segment in joint space (:meth:`TendonActuation.nearest_reachable` offers the
  one closest to a requested pose; contact adds more);
- integrators may only grow along ``J_aᵀ`` and not further into a clipped
  bound (:meth:`TendonActuation.guard_increment`): a plain projected joint-space
  PID integrates the error the tendon cannot act on and winds up without end.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from funnelgrasp.controllers import kernel
from funnelgrasp.controllers.gains import scalar_gain
from funnelgrasp.plant import FingerModel, FingerParams
from funnelgrasp.tasks import TaskLimits

__all__ = ["ACTION_BOUNDS", "TendonActuation", "clip_torque"]

Array = npt.NDArray[np.float64]

#: Default actuator bounds, the tasks' (``TaskLimits``): tension [N], joint torque [N·m].
ACTION_BOUNDS = {
    "tendon": TaskLimits().tension_max,
    "joint_torque": TaskLimits().joint_torque_max,
}


def clip_torque(torque: Array, bound: float | None) -> Array:
    """Joint torques clipped to ``±bound`` [N·m] (``None``: no bound)."""
    return torque if bound is None else np.clip(torque, -bound, bound)


class TendonActuation:
    """The tendon of the finger as an actuator for joint-space designs.

    Args:
        params: The finger.
        tension_max: Largest tension ``F_max`` [N].
    """

    def __init__(
        self,
        params: FingerParams | None = None,
        tension_max: float = ACTION_BOUNDS["tendon"],
    ) -> None:
        """Store the tendon Jacobian and the bound."""
        self.model = FingerModel(params)
        self.jacobian = self.model.tendon_jacobian()  # J_a [m/rad]
        self.tension_max = scalar_gain("tension_max", tension_max, "N")
        self._model = kernel.pack_model(self.model.params)

    def _through(
        self,
        torque: Array,
        increment: Array | None = None,
        unclipped: Array | None = None,
    ) -> Array:
        """:func:`~.kernel.tendon_rows` of designs ``(N, 2)``: the controllers' own map."""
        design = np.ascontiguousarray(np.reshape(torque, (-1, 2)), dtype=np.float64)
        n = design.shape[0]
        steps = (
            np.zeros_like(design)
            if increment is None
            else np.ascontiguousarray(np.reshape(increment, (-1, 2)), dtype=np.float64)
        )
        given = (
            np.full(n, np.nan)
            if unclipped is None
            else np.ascontiguousarray(
                np.broadcast_to(unclipped, (n,)), dtype=np.float64
            )
        )
        out = np.empty((n, 4))
        kernel.tendon_rows(
            design, steps, given, self.tension_max, 1.0, self._model, out
        )
        return out

    def unclipped_tension(self, torque: Array) -> Array:
        """``J_a τ / |J_a|²`` [N]: the least-squares tension of a torque design ``(N, 2)``."""
        return self._through(torque)[:, 0].reshape(np.shape(torque)[:-1])

    def tension(self, torque: Array) -> Array:
        """The tension ``(N,)`` [N] a torque design ``(N, 2)`` [N·m] maps to, in bounds."""
        return self._through(torque)[:, 1].reshape(np.shape(torque)[:-1])

    def torque(self, tension: Array) -> Array:
        """``J_aᵀ F_a`` ``(N, 2)`` [N·m]."""
        return self.model.tendon_torque(tension)

    def guard_increment(self, increment: Array, unclipped: Array) -> Array:
        """An integrator increment ``(N, 2)`` that cannot wind up.

        Only its component along ``J_aᵀ`` is kept (the tendon cannot act on the
        rest), and it is dropped where the tension is clipped and the increment
        would push further into the bound.

        Args:
            increment: The joint-space integrator increment [N·m].
            unclipped: :meth:`unclipped_tension` of the current design [N].
        """
        increment = np.asarray(increment, dtype=np.float64)
        out = self._through(np.zeros_like(increment), increment, np.ravel(unclipped))
        return out[:, 2:4].reshape(increment.shape)

    def equilibrium(self, tension: npt.ArrayLike) -> Array:
        """The rest pose ``q_rest + K⁻¹ J_aᵀ F_a`` [rad] without contact."""
        return self.model.static_equilibrium(tension)

    @property
    def rest_path(self) -> Array:
        """``dq*/dF_a = K⁻¹ J_aᵀ`` [rad/N]: the rest poses form a line along it."""
        return self.jacobian / self.model.params.stiffness

    def rest_tension(self, q: npt.ArrayLike) -> Array:
        """The tension [N] whose rest pose is nearest ``q`` (Euclidean), not clipped.

        0 at ``q_rest``, negative for poses opened past it.
        """
        path = self.rest_path
        offset = np.asarray(q, dtype=np.float64) - self.model.params.q_rest
        return offset @ path / float(path @ path)

    def nearest_reachable(self, q: npt.ArrayLike) -> tuple[Array, Array]:
        """The reachable rest pose closest to ``q`` [rad] (Euclidean in joint space).

        This is the target to ask for. A tendon controller asked for an
        unreachable ``q`` settles elsewhere on the path: where the tendon
        component of its error torque vanishes (for the GAC, ``J_a K_cp x̃ = 0``),
        which weighs the joints by their pulley radii, not equally.

        Returns:
            ``(q*, F*)``: the pose and the tension [N] that holds it, ``F*`` in
            ``[0, F_max]``.
        """
        tension = np.clip(self.rest_tension(q), 0.0, self.tension_max)
        return self.equilibrium(tension), tension

    def is_reachable(
        self, q: npt.ArrayLike, tolerance: float = 1e-6
    ) -> npt.NDArray[np.bool_]:
        """Whether ``q`` is a rest pose the tendon can hold without contact."""
        q = np.asarray(q, dtype=np.float64)
        nearest, _ = self.nearest_reachable(q)
        return np.linalg.norm(q - nearest, axis=-1) <= tolerance
