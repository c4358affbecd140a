"""The Grasp Stabilization closed loop: the contact-force controller and the observer on an object.

The continuous-time counterpart of
:class:`~funnelgrasp.controllers.force.ContactForceController` in tendon mode
(what the finger has: one tendon that only pulls), pressing on an object the
controller does not know, with the Nicosia–Tomei observer in the loop. It
runs in the same compiled kernel as Theorem 1's loop
(:mod:`.loop_kernel`, ``G_MODE = MODE_STABILIZE``).

Why tendon mode. In ``joint_torque`` mode the force controller integrates
along one torque direction (one force is one degree of freedom), so its
equilibria form a curve and the linearisation has a zero eigenvalue: no
quadratic Lyapunov function, no sampled goal set. The tendon has one degree
of freedom too, so the integrator is a scalar, a tension ``w`` [N]
(``ε = w J_aᵀ``), and with the contact's three equations (two joints in
equilibrium, ``F = F_ref``) for three unknowns (``q``, ``w``) the equilibrium
is isolated (docs/funnels.md).

Closed-loop state ``X``::

    [q_p, q_d, q̇_p, q̇_d, x̂₁_p, x̂₁_d, x̂₂_p, x̂₂_d, w, s, ṡ]

(``s, ṡ``: a movable object's slide coordinate [m, m/s]; absent for a fixed
object). ``z = X − X*`` with the estimates as estimation errors
(``z₁ = x̂₁ − q``, ``z₂ = x̂₂ − q̇``), as in Theorem 1.

At the equilibrium the observer's velocity estimate is biased (``x̂₂* ≠ 0``):
the observer models the measured force at the fingertip perpendicular to the
distal link (``a_d = l_d``), the plant presses on the pad where the disk
touches it, and the difference is a constant unknown torque; the integrator
takes up what ``K_fd x̂₂*`` asks for.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from funnelgrasp.controllers.actuation import ACTION_BOUNDS
from funnelgrasp.controllers.gains import FORCE_GAINS, TABLE_II
from funnelgrasp.funnels.closed_loop import (
    MAX_INTEGRATOR,
    STATE_NAMES,
    Z_OF_X,
    BatchedLoop,
    ClosedLoop,
    observer_reference_rates,
)
from funnelgrasp.funnels.loop_kernel import (
    G_FORCE_REF,
    G_KFD,
    G_KFI,
    G_KFP,
    G_TENSION_MAX,
    MODE_STABILIZE,
)
from funnelgrasp.plant import (
    DiskObject,
    FingerModel,
    FingerParams,
    FingerPlant,
    kernel,
    pack_plant_params,
)
from funnelgrasp.plant.system import contact_state
from funnelgrasp.tasks import TaskLimits, nominal_object, pose_pressing

__all__ = ["StabilizationLoop", "stabilization_reference_rates"]

Array = npt.NDArray[np.float64]

#: the finger's and the observer's columns are Theorem 1's loop's; the integrator
#: is a tension here (the tendon's one degree of freedom)
_FINGER_NAMES = (*STATE_NAMES[:8], "integrator_tension")
_FINGER_UNITS = (*ClosedLoop.units[:8], "tension")
#: divergence bounds (symmetric) of every column; the joint angles' are replaced
#: by the joint limits
_FINGER_LIMITS = [*ClosedLoop.limits[1, :8], MAX_INTEGRATOR]
#: [s] how long the loop runs from the guess before the solver polishes it
SETTLE_TIME = 30.0


@dataclass
class StabilizationLoop(BatchedLoop):
    """The contact-force controller (tendon mode) + observer pressing on an object.

    Args:
        params: The finger.
        obj: The object (unknown to the controller); the middle of the
            environment's :class:`~funnelgrasp.tasks.ObjectRanges` if
            ``None`` (:func:`~funnelgrasp.tasks.nominal_object`).
        force_reference: ``F_ref`` [N].
        K_fp: Proportional gain [-] (force error in torque space to torque).
        K_fd: Damping gain on ``x̂₂`` [N·m·s/rad].
        K_fi: Integral gain [1/s].
        K_od: Observer position-injection gain [1/s] (Table II: 500).
        K_op: Observer velocity-injection gain [N·m/rad] (Table II: 5.8).
        disturbance: Constant unknown joint torque ``τ_e`` [N·m], ``(2,)``.
        tension_max: Tendon tension bound [N]; the environment's (10 N) by
            default, ``inf`` for none. The tension is always clipped at 0 (the
            tendon never pushes), and the integrator does not wind up into
            either bound (as :meth:`TendonActuation.guard_increment`).
        joint_limits: ``((q_p_min, q_p_max), (q_d_min, q_d_max))`` [rad]: a
            sample leaving them stops as diverged (the environment's episode
            ends there too); the environment's by default, ``None`` for none.
    """

    params: FingerParams = field(default_factory=FingerParams)
    obj: DiskObject | None = None
    force_reference: float = 0.35
    K_fp: npt.ArrayLike = FORCE_GAINS.K_fp
    K_fd: npt.ArrayLike = FORCE_GAINS.K_fd
    K_fi: npt.ArrayLike = FORCE_GAINS.K_fi
    K_od: npt.ArrayLike = TABLE_II.K_od
    K_op: npt.ArrayLike = TABLE_II.K_op
    disturbance: tuple[float, float] = (0.0, 0.0)
    tension_max: float = ACTION_BOUNDS["tendon"]
    joint_limits: tuple[tuple[float, float], tuple[float, float]] | None = (
        TaskLimits().joint_limits
    )

    def __post_init__(self) -> None:
        """Validate and pack the gains, the object and the finger."""
        if self.obj is None:
            self.obj = nominal_object(self.params)
        self._pack_gains(
            (
                (G_KFP, "K_fp", "-"),
                (G_KFD, "K_fd", "N·m·s/rad"),
                (G_KFI, "K_fi", "1/s"),
            ),
            MODE_STABILIZE,
        )
        if not (math.isfinite(self.force_reference) and self.force_reference > 0):
            raise ValueError(
                "force_reference must be positive and finite [N], got "
                f"{self.force_reference!r}"
            )
        if not (self.tension_max > 0):
            raise ValueError(
                f"tension_max must be positive [N] (inf: none), got {self.tension_max!r}"
            )
        self.gains[G_FORCE_REF : G_FORCE_REF + 2] = self.force_reference
        self.gains[G_TENSION_MAX] = self.tension_max
        self.movable = self.obj.movable
        extra = 2 if self.movable else 0
        self.state_names = _FINGER_NAMES + (("slide", "slide_rate") if extra else ())
        self.units = _FINGER_UNITS + (("displacement", "speed") if extra else ())
        bound = np.array(
            _FINGER_LIMITS
            + ([kernel.MAX_DISPLACEMENT, kernel.MAX_SPEED] if extra else [])
        )
        self.limits = np.stack([-bound, bound])
        if self.joint_limits is not None:
            stops = np.asarray(self.joint_limits, dtype=np.float64)
            if stops.shape != (2, 2) or not np.all(stops[:, 0] < stops[:, 1]):
                raise ValueError(
                    "joint_limits must be ((q_p_min, q_p_max), (q_d_min, q_d_max)) "
                    f"[rad] with min < max, got {self.joint_limits!r}"
                )
            self.limits[:, 0:2] = stops.T
        self.z_of_x = np.eye(self.n_states)
        self.z_of_x[:8, :8] = Z_OF_X[:8, :8]
        self.model = FingerModel(self.params)
        self.plant = FingerPlant(self.params, self.obj)
        self.packed_params = pack_plant_params(self.params, self.obj)[None, :]
        self._equilibrium: Array | None = None

    def contact_force(self, x: npt.ArrayLike) -> Array:
        """The fingertip (distal-link) normal force [N] the sensor reads at states ``x``."""
        states = self._states(x, "x")
        plant_states = np.zeros((states.shape[0], kernel.N_STATES))
        plant_states[:, 0:4] = states[:, 0:4]
        if self.movable:
            plant_states[:, 4:6] = states[:, 9:11]
        force = contact_state(self.plant, plant_states).normal_force[:, 1]
        return force if np.ndim(x) > 1 else force[0]

    def tension(self, x: npt.ArrayLike) -> Array:
        """The tendon tension [N] the controller applies at states ``x``."""
        states = self._states(x, "x")
        tension = np.array([_control(self, row)[-1] for row in states])
        return tension if np.ndim(x) > 1 else tension[0]

    def equilibrium(self) -> Array:
        """The pressing equilibrium ``X*`` (``F = F_ref`` at rest), solved numerically.

        The guess is the rest pose on the tendon's path that presses with
        ``F_ref`` (:func:`~funnelgrasp.tasks.pose_pressing`), estimates
        exact, zero integrator; the loop runs :data:`SETTLE_TIME` from it and
        :func:`scipy.optimize.fsolve` polishes the end.

        Raises:
            ValueError: If the object lies off the finger's closing path, or
                the loop does not settle to a pressing equilibrium with the
                tension inside ``(0, tension_max)`` (the message names
                ``force_reference``, ``tension_max`` and ``obj``).
        """
        if self._equilibrium is None:
            settings = (
                f"force_reference = {self.force_reference!r} N, tension_max = "
                f"{self.tension_max!r} N, obj = {self.obj!r}"
            )
            guess = np.zeros(self.n_states)
            try:
                guess[0:2] = guess[4:6] = pose_pressing(
                    self.params,
                    self.obj,
                    self.force_reference,
                    min(self.tension_max, 100.0),
                )
            except ValueError as error:
                raise ValueError(
                    f"the finger cannot press on obj with this force: {settings} ({error})"
                ) from error
            settled = self._integrate(
                guess[None, :], guess, None, None, round(SETTLE_TIME / 1e-5), 1e-5, 1000
            )
            try:
                if settled.diverged[0]:
                    raise RuntimeError("the loop left its bounds from the guess")
                solution = self._solve_equilibrium(settled.x_end[0])
            except RuntimeError as error:
                raise ValueError(
                    f"no pressing equilibrium: {settings} ({error})"
                ) from error
            force, tension = self.contact_force(solution), self.tension(solution)
            if not (
                abs(force - self.force_reference) < 1e-6
                and 0.0 < tension < self.tension_max
            ):
                raise ValueError(
                    f"no pressing equilibrium inside the tension bounds: {settings} (the "
                    f"loop rests at F = {force:.4g} N with a tension of {tension:.4g} N)"
                )
            self._equilibrium = solution
        return self._equilibrium.copy()

    def config(self) -> dict[str, object]:
        """The gains, the object and the settings, for the JSON records."""
        return {
            "loop": "stabilize",
            "object": self.obj.to_dict(),
            "force_reference": self.force_reference,
            "K_fp": self.K_fp.tolist(),
            "K_fd": self.K_fd.tolist(),
            "K_fi": self.K_fi.tolist(),
            "K_od": self.K_od.tolist(),
            "K_op": self.K_op.tolist(),
            "disturbance": list(self.disturbance),
            "tension_max": self.tension_max,
            "joint_limits": self.joint_limits,
        }


def _control(
    loop: StabilizationLoop, x: Array
) -> tuple[float, float, Array, Array, float, float]:
    """The controller at one state, in numpy: force, its error, ``n``, ``J_cᵀ[0, 1]``, tensions."""
    model = loop.model
    q, qdot_hat, integrator = x[0:2], x[6:8], x[8]
    force = float(loop.contact_force(x))
    error = force - loop.force_reference
    lever = model.contact_jacobian(q)[1]  # J_cᵀ [0, 1]
    direction = lever / np.linalg.norm(lever)
    design = (
        model.spring_torque(q) - loop.K_fp * error * direction - loop.K_fd * qdot_hat
    )
    tendon = model.tendon_jacobian()
    unclipped = float(tendon @ design / (tendon @ tendon)) + integrator
    return (
        force,
        error,
        direction,
        lever,
        unclipped,
        float(np.clip(unclipped, 0.0, loop.tension_max)),
    )


def stabilization_reference_rates(loop: StabilizationLoop, x: npt.ArrayLike) -> Array:
    """``Ẋ`` of one state written out in numpy on :class:`FingerModel` and the plant's contact.

    An independent statement of the controller, the tendon and the observer
    (the plant's accelerations come from :meth:`FingerPlant`'s kernel, tested
    on its own), for the tests.
    """
    x = np.asarray(x, dtype=np.float64)
    model = loop.model
    q, qdot, q_hat, qdot_hat = x[0:2], x[2:4], x[4:6], x[6:8]
    plant_state = np.zeros(kernel.N_STATES)
    plant_state[0:4] = x[0:4]
    if loop.movable:
        plant_state[4:6] = x[9:11]
    force, error, direction, lever, unclipped, tension = _control(loop, x)
    tendon = model.tendon_jacobian()
    u = np.zeros((1, kernel.N_INPUTS))
    u[0, 0] = tension
    u[0, 1:3] = loop.disturbance
    plant_rates = np.empty((1, kernel.N_STATES))
    kernel.derivative_batch(
        0.0, plant_state[None, :], u, loop.packed_params, plant_rates
    )
    known = model.tendon_torque(tension) - force * lever
    rate = -loop.K_fi * error * direction  # the controller's, then kept along n
    integrator_rate = (
        float(rate @ direction) * float(direction @ tendon) / float(tendon @ tendon)
    )
    if (unclipped <= 0.0 and integrator_rate < 0.0) or (
        unclipped >= loop.tension_max and integrator_rate > 0.0
    ):
        integrator_rate = 0.0  # the anti-windup of TendonActuation.guard_increment
    rates = [
        qdot,
        plant_rates[0, 2:4],
        *observer_reference_rates(loop, q, q_hat, qdot_hat, known),
        [integrator_rate],
    ]
    if loop.movable:
        rates.append(plant_rates[0, 4:6])
    return np.concatenate(rates)
