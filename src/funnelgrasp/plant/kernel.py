"""The compiled plant kernel: finger + object + disturbance, RK4 over batches.

Everything the simulation needs per step is here, written once in scalar form
and compiled with numba (docs/design.md, section 6). Python-facing wrappers live in
:mod:`funnelgrasp.sim.integrators`; the readable numpy model in
:mod:`funnelgrasp.plant.model` is the independent reference the tests compare
against.

State ``x`` (length :data:`N_STATES`): ``[q_p, q_d, q̇_p, q̇_d, s, ṡ]`` where
``s`` is the object's displacement along its slide [m] (zero for a fixed or
absent object).

Input ``u`` (length :data:`N_INPUTS`): ``[F_a, τ_p, τ_d, F_x, F_y]``: tendon
tension [N] (used as given: the caller enforces ``F_a ≥ 0``), direct joint
torques [N·m] (the paper's idealised actuation), and a world-frame force on the
fingertip [N].

Parameters ``p`` have shape ``(N, N_PARAMS)`` or ``(1, N_PARAMS)`` (shared by
the whole batch); build rows with :func:`funnelgrasp.plant.objects.pack_plant_params`.
"""

from __future__ import annotations

import math
import os

import numba
import numpy as np

# The threaded kernels' OpenMP workers go to sleep when a loop ends instead of
# spinning for the next one: between two env steps they would spin through the
# Python side (resets, info), and on a machine shared with other work the
# spinning took the cores the next step needed (1024 envs then ran 2-3x slower
# than the serial kernel; asleep, at least as fast). A value set before the
# program starts wins (OMP_WAIT_POLICY=active spins, as OpenMP does by default);
# it must be set before the first threaded call starts the workers.
os.environ.setdefault("OMP_WAIT_POLICY", "passive")

__all__ = [
    "BROAD_PHASE_ACCELERATION",
    "BROAD_PHASE_MARGIN",
    "CONTACT_PER_LINK",
    "C_DISTANCE",
    "C_FINGERTIP_FORCE",
    "C_FORCE_X",
    "C_FORCE_Y",
    "C_MOMENT",
    "C_NORMAL",
    "C_PENETRATION",
    "MAX_ANGLE",
    "MAX_DISPLACEMENT",
    "MAX_RATE",
    "MAX_SPEED",
    "N_CONTACT_OUTPUTS",
    "N_FINGER_PARAMS",
    "N_INPUTS",
    "N_PARAMS",
    "N_STATES",
    "PARALLEL_THRESHOLD",
    "P_CENTER_X",
    "P_CENTER_Y",
    "P_CONTACT_DAMPING",
    "P_CONTACT_EXPONENT",
    "P_CONTACT_STIFFNESS",
    "P_DIST_AMPLITUDE_D",
    "P_DIST_AMPLITUDE_P",
    "P_DIST_B_D",
    "P_DIST_B_P",
    "P_DIST_FREQUENCY",
    "P_DIST_OFFSET_D",
    "P_DIST_OFFSET_P",
    "P_DIST_PHASE",
    "P_DIST_START",
    "P_D_D",
    "P_D_P",
    "P_FRICTION",
    "P_FRICTION_VELOCITY",
    "P_HAS_OBJECT",
    "P_INVERSE_MASS",
    "P_K_D",
    "P_K_P",
    "P_L_D",
    "P_L_P",
    "P_M_D",
    "P_M_P",
    "P_PAD_RADIUS",
    "P_Q_D0",
    "P_Q_P0",
    "P_RADIUS",
    "P_R_D",
    "P_R_P",
    "P_SLIDE_DAMPING",
    "P_SLIDE_STIFFNESS",
    "P_SLIDE_X",
    "P_SLIDE_Y",
    "STATUS_DIVERGED",
    "STATUS_OK",
    "advance",
    "check_shapes",
    "contact_batch",
    "contact_load",
    "contact_one",
    "derivative",
    "derivative_batch",
    "derivative_trig",
    "empty_status",
    "link_contacts",
    "link_inertias",
    "mass_from_inertias",
    "mass_terms",
    "rk4_parallel",
    "rk4_serial",
]


# ----------------------------------------------------------------- layout
N_STATES = 6
N_INPUTS = 5
N_FINGER_PARAMS = 12
(
    P_L_P,
    P_L_D,
    P_R_P,
    P_R_D,
    P_M_P,
    P_M_D,
    P_K_P,
    P_K_D,
    P_Q_P0,
    P_Q_D0,
    P_D_P,
    P_D_D,
) = range(12)
(
    P_HAS_OBJECT,
    P_CENTER_X,
    P_CENTER_Y,
    P_RADIUS,
    P_PAD_RADIUS,
    P_CONTACT_STIFFNESS,
    P_CONTACT_DAMPING,
    P_CONTACT_EXPONENT,
    P_FRICTION,
    P_FRICTION_VELOCITY,
    P_INVERSE_MASS,
    P_SLIDE_X,
    P_SLIDE_Y,
    P_SLIDE_STIFFNESS,
    P_SLIDE_DAMPING,
) = range(12, 27)
(
    P_DIST_OFFSET_P,
    P_DIST_OFFSET_D,
    P_DIST_AMPLITUDE_P,
    P_DIST_AMPLITUDE_D,
    P_DIST_FREQUENCY,
    P_DIST_PHASE,
    P_DIST_START,
    P_DIST_B_P,
    P_DIST_B_D,
) = range(27, 36)
N_PARAMS = 36

#: Per-sample status codes written by the integrators.
STATUS_OK = 0
STATUS_DIVERGED = 1
#: [rad], [rad/s], [m] and [m/s]: a state beyond these bounds counts as diverged.
MAX_ANGLE = 1.0e3
MAX_RATE = 1.0e6
MAX_DISPLACEMENT = 1.0e3
MAX_SPEED = 1.0e6
#: Below this many samples the serial kernel is used (no thread start-up cost).
PARALLEL_THRESHOLD = 512

#: Contact outputs, per link (proximal block first, then distal): normal force
#: [N], world force on the finger x and y [N], penetration [m] (negative: the
#: gap), the contact point's distance along the link [m], and the friction's
#: moment about the link's centre line [N·m] (friction acts on the pad surface).
CONTACT_PER_LINK = 6
(C_NORMAL, C_FORCE_X, C_FORCE_Y, C_PENETRATION, C_DISTANCE, C_MOMENT) = range(6)
N_CONTACT_OUTPUTS = 2 * CONTACT_PER_LINK
#: Column of the fingertip (distal-link) normal force, what the sensor reads.
C_FINGERTIP_FORCE = CONTACT_PER_LINK + C_NORMAL

_jit = numba.njit(cache=True, fastmath=False, nogil=True)
# the pieces of one RK4 step are inlined into its loop so that the compiler keeps
# the per-finger parameters in registers across the step's four evaluations
# (moving a call of a compiled, not inlined, function such as link_contacts into
# an inlined helper can leave numba counting the arrays' references at each call:
# compare the NRT_incref calls of inspect_llvm() before and after such a move)
_inline = numba.njit(cache=True, fastmath=False, nogil=True, inline="always")


@_inline
def _closest_on_link(px, py, ex, ey, length, cx, cy):
    """``(a, dx, dy)``: the point of a link's centre line closest to the disk centre.

    ``a`` [m] is its distance along the link from the base ``(px, py)`` (unit
    direction ``(ex, ey)``, clamped to ``[0, length]``) and ``(dx, dy)`` [m] the
    vector from the disk centre ``(cx, cy)`` to it.
    """
    a = (cx - px) * ex + (cy - py) * ey
    if a < 0.0:
        a = 0.0
    elif a > length:
        a = length
    return a, px + a * ex - cx, py + a * ey - cy


@_inline
def _normal_force(penetration, penetration_rate, p, row):
    """Hunt–Crossley normal force [N] at a ``penetration`` [m] growing at ``penetration_rate`` [m/s].

    ``k δⁿ (1 + λ δ̇)``, clipped at zero: the contact never pulls.
    """
    exponent = p[row, P_CONTACT_EXPONENT]
    if exponent == 1.5:  # Hertz, the common case: avoid pow
        elastic = p[row, P_CONTACT_STIFFNESS] * penetration * math.sqrt(penetration)
    else:
        elastic = p[row, P_CONTACT_STIFFNESS] * penetration**exponent
    fn = elastic * (1.0 + p[row, P_CONTACT_DAMPING] * penetration_rate)
    if fn < 0.0:
        fn = 0.0
    return fn


@_inline
def _friction_force(fn, slip, p, row):
    """Regularised Coulomb friction [N] along the tangent, for normal force ``fn`` [N] and sliding speed ``slip`` [m/s].

    ``−μ F_n z / sqrt(1 + z²)`` with ``z = slip / v_ε``: an algebraic sigmoid, as
    smooth as tanh and a third cheaper here.
    """
    z = slip / p[row, P_FRICTION_VELOCITY]
    return -p[row, P_FRICTION] * fn * z / math.sqrt(1.0 + z * z)


@_jit
def _link_contact(px, py, ex, ey, length, vax, vay, omega, s, sdot, p, row, exact_gap):
    """Contact of one link, a capsule around the segment from ``(px, py)`` along ``(ex, ey)``.

    A point at distance ``a`` along the centre line moves at ``va + a · ve``
    (``va`` the base point's velocity, ``ve = omega · (−ey, ex)`` the rate of
    the unit vector), and the link turns at ``omega``. The normal force acts
    through the closest point of the centre line; friction acts on the pad
    surface, a pad radius nearer the disk, whose sliding speed includes
    ``−pad · omega``.

    Returns:
        ``(fn, fx, fy, penetration, a, moment)``: normal force, world force on the
        finger, penetration, contact distance along the link, and the moment of
        the friction force about the centre line.
    """
    cx = p[row, P_CENTER_X] + s * p[row, P_SLIDE_X]
    cy = p[row, P_CENTER_Y] + s * p[row, P_SLIDE_Y]
    # closest point of the link's centre line to the disk centre
    a, dx, dy = _closest_on_link(px, py, ex, ey, length, cx, cy)
    reach = p[row, P_RADIUS] + p[row, P_PAD_RADIUS]
    dist_squared = dx * dx + dy * dy
    if dist_squared >= reach * reach:  # apart
        # the dynamics only need to know there is no force; the gap costs a sqrt
        gap = math.sqrt(dist_squared) - reach if exact_gap else 1.0
        return 0.0, 0.0, 0.0, -gap, a, 0.0
    dist = math.sqrt(dist_squared)
    penetration = reach - dist
    if dist > 1e-12:
        nx = dx / dist
        ny = dy / dist
    else:  # centre on the link: push along the link normal
        nx = -ey
        ny = ex
    # relative velocity of the finger's material point against the disk
    vex = -ey * omega
    vey = ex * omega
    vx = vax + a * vex - sdot * p[row, P_SLIDE_X]
    vy = vay + a * vey - sdot * p[row, P_SLIDE_Y]
    fn = _normal_force(penetration, -(vx * nx + vy * ny), p, row)
    # regularised Coulomb friction against the pad surface's sliding velocity
    tx = -ny
    ty = nx
    pad = p[row, P_PAD_RADIUS]
    ft = _friction_force(fn, vx * tx + vy * ty - pad * omega, p, row)
    return fn, fn * nx + ft * tx, fn * ny + ft * ty, penetration, a, -pad * ft


@_jit
def link_contacts(
    cos_p,
    sin_p,
    cos_a,
    sin_a,
    x2,
    x3,
    s,
    sdot,
    p,
    row,
    exact_gap,
    proximal=True,
    distal=True,
):
    """Contact on both links: the proximal 6-tuple of :func:`_link_contact`, then the distal.

    ``cos_p, sin_p`` are of ``q_p`` and ``cos_a, sin_a`` of ``q_p + q_d``. With
    ``exact_gap`` False, a link apart from the disk reports a penetration of
    −1 instead of its true gap (the dynamics need no more); ``proximal`` or
    ``distal`` False skips that link (the broad phase found it clear).
    """
    l_p = p[row, P_L_P]
    rate = x2 + x3
    # proximal link: base at the palm joint, direction (cos_p, sin_p)
    fn_p, fx_p, fy_p, pen_p, a_p, m_p = 0.0, 0.0, 0.0, -1.0, 0.0, 0.0
    if proximal:
        fn_p, fx_p, fy_p, pen_p, a_p, m_p = _link_contact(
            0.0, 0.0, cos_p, sin_p, l_p, 0.0, 0.0, x2, s, sdot, p, row, exact_gap
        )
    # distal link: base at the distal joint, which moves with the proximal link
    fn_d, fx_d, fy_d, pen_d, a_d, m_d = 0.0, 0.0, 0.0, -1.0, 0.0, 0.0
    if distal:
        kx = l_p * cos_p
        ky = l_p * sin_p
        kvx = -ky * x2  # the distal joint's velocity
        kvy = kx * x2
        l_d = p[row, P_L_D]
        fn_d, fx_d, fy_d, pen_d, a_d, m_d = _link_contact(
            kx, ky, cos_a, sin_a, l_d, kvx, kvy, rate, s, sdot, p, row, exact_gap
        )
    if distal and proximal and a_d == 0.0 and a_p == l_p and fn_p > 0.0:
        # both links touch at the knuckle: one contact, counted on the proximal link
        fn_d, fx_d, fy_d, m_d = 0.0, 0.0, 0.0, 0.0
    return fn_p, fx_p, fy_p, pen_p, a_p, m_p, fn_d, fx_d, fy_d, pen_d, a_d, m_d


@_inline
def link_inertias(p, row):
    """``(a, b, c)`` [kg·m²]: the constants of the mass matrix (:func:`mass_terms`).

    ``M = [[a + 2 b cos q_d, c + b cos q_d], [c + b cos q_d, c]]`` and the
    Coriolis coefficient is ``b sin q_d``; uniform rods (Assumption 3). The
    integrator forms them once per sample rather than at every evaluation.
    """
    l_p = p[row, P_L_P]
    l_d = p[row, P_L_D]
    m_p = p[row, P_M_P]
    m_d = p[row, P_M_D]
    return (
        m_p * l_p * l_p / 3.0
        + m_d * l_d * l_d / 12.0
        + m_d * (l_p * l_p + l_d * l_d / 4.0),
        0.5 * m_d * l_p * l_d,
        m_d * l_d * l_d / 3.0,
    )


@_inline
def mass_from_inertias(inertias, cos_d, sin_d):
    """:func:`mass_terms` from :func:`link_inertias`' constants."""
    inertia_a, inertia_b, inertia_c = inertias
    return (
        inertia_a + 2.0 * inertia_b * cos_d,
        inertia_c + inertia_b * cos_d,
        inertia_c,
        inertia_b * sin_d,
    )


@_inline
def mass_terms(p, row, cos_d, sin_d):
    """``(M11, M12, M22, h)`` with ``C = h [[-q̇_d, -(q̇_p+q̇_d)], [q̇_p, 0]]`` (docs/design.md §3).

    Uniform rods (Assumption 3); ``cos_d, sin_d`` are of ``q_d``.
    """
    return mass_from_inertias(link_inertias(p, row), cos_d, sin_d)


@_jit
def derivative(t, x0, x1, x2, x3, x4, x5, u, urow, p, row, disturbance_on):
    """``ẋ`` of the plant as a 6-tuple, with input ``u[urow]`` and parameters ``p[row]``.

    ``disturbance_on`` says whether the disturbance has started; the integrator
    decides it once per step (at the step's midpoint) so that a step ending at
    the onset sees none of it and RK4 keeps its order when steps align with it.
    """
    return derivative_trig(
        t,
        x0,
        x1,
        x2,
        x3,
        x4,
        x5,
        math.cos(x0),
        math.sin(x0),
        math.cos(x1),
        math.sin(x1),
        u,
        urow,
        p,
        row,
        disturbance_on,
    )


@_inline
def _finger_torques(x0, x1, x2, x3, h, cos_p, sin_p, cos_a, sin_a, u, urow, p, row):
    """``(τ_p, τ_d)`` [N·m] of the inputs ``u[urow]`` less the Coriolis, damper and spring torques.

    The inputs: tendon tension through ``r``, direct joint torques, and the
    fingertip force through ``J(q)ᵀ``. ``h`` is the Coriolis coefficient of
    :func:`mass_terms`; ``cos_a, sin_a`` are of ``q_p + q_d``.
    """
    # C q̇ with C = h [[-q̇_d, -(q̇_p+q̇_d)], [q̇_p, 0]]
    coriolis_p = -h * x3 * (2.0 * x2 + x3)
    coriolis_d = h * x2 * x2
    tau_p = (
        u[urow, 1]
        + p[row, P_R_P] * u[urow, 0]
        - coriolis_p
        - p[row, P_D_P] * x2
        - p[row, P_K_P] * (x0 - p[row, P_Q_P0])
    )
    tau_d = (
        u[urow, 2]
        + p[row, P_R_D] * u[urow, 0]
        - coriolis_d
        - p[row, P_D_D] * x3
        - p[row, P_K_D] * (x1 - p[row, P_Q_D0])
    )
    fx = u[urow, 3]
    fy = u[urow, 4]
    tip_d = p[row, P_L_D] * (-sin_a * fx + cos_a * fy)
    tau_p += p[row, P_L_P] * (-sin_p * fx + cos_p * fy) + tip_d
    tau_d += tip_d
    return tau_p, tau_d


@_inline
def _disturbance_forces(t, p, row):
    """``(F_p, F_d)`` [N]: the sinusoidal link disturbance's forces at ``t`` [s]."""
    wave = math.sin(p[row, P_DIST_FREQUENCY] * t + p[row, P_DIST_PHASE])
    return (
        p[row, P_DIST_OFFSET_P] + p[row, P_DIST_AMPLITUDE_P] * wave,
        p[row, P_DIST_OFFSET_D] + p[row, P_DIST_AMPLITUDE_D] * wave,
    )


@_inline
def _add_disturbance(tau_p, tau_d, force_p, force_d, cos_d, p, row):
    """``(τ_p, τ_d)`` [N·m] plus the torques of the link disturbance's forces [N].

    The disturbance forces (:func:`_disturbance_forces`) act on the links
    through ``J_eᵀ``.
    """
    b_d = p[row, P_DIST_B_D]
    tau_p += p[row, P_DIST_B_P] * force_p + (b_d + p[row, P_L_P] * cos_d) * force_d
    tau_d += b_d * force_d
    return tau_p, tau_d


@_inline
def _slide_acceleration(push, x4, x5, inverse_mass, p, row):
    """``s̈`` [m/s²] of the object under the contact's ``push`` [N] and its slide's spring and damper.

    The spring and damper act whether or not the finger touches.
    """
    return inverse_mass * (
        push - p[row, P_SLIDE_STIFFNESS] * x4 - p[row, P_SLIDE_DAMPING] * x5
    )


@_inline
def _joint_accelerations(m11, m12, m22, tau_p, tau_d):
    """``(q̈_p, q̈_d)`` [rad/s²] = ``M⁻¹ τ`` for the mass matrix ``[[m11, m12], [m12, m22]]``."""
    inverse_det = 1.0 / (m11 * m22 - m12 * m12)
    return (
        (m22 * tau_p - m12 * tau_d) * inverse_det,
        (m11 * tau_d - m12 * tau_p) * inverse_det,
    )


@_inline
def derivative_trig(
    t,
    x0,
    x1,
    x2,
    x3,
    x4,
    x5,
    cos_p,
    sin_p,
    cos_d,
    sin_d,
    u,
    urow,
    p,
    row,
    disturbance_on,
    proximal_near=True,
    distal_near=True,
):
    """:func:`derivative` with the sines and cosines of ``q_p`` and ``q_d`` given.

    ``proximal_near`` / ``distal_near`` False skip that link's contact law (the
    integrator's broad phase has shown it clear of the object for the step).
    """
    force_p, force_d = _disturbance_forces(t, p, row) if disturbance_on else (0.0, 0.0)
    return _derivative_forced(
        t,
        x0,
        x1,
        x2,
        x3,
        x4,
        x5,
        cos_p,
        sin_p,
        cos_d,
        sin_d,
        u,
        urow,
        p,
        row,
        disturbance_on,
        force_p,
        force_d,
        proximal_near,
        distal_near,
        link_inertias(p, row),
    )


@_inline
def _derivative_forced(
    t,
    x0,
    x1,
    x2,
    x3,
    x4,
    x5,
    cos_p,
    sin_p,
    cos_d,
    sin_d,
    u,
    urow,
    p,
    row,
    disturbance_on,
    force_p,
    force_d,
    proximal_near,
    distal_near,
    inertias,
):
    """:func:`derivative_trig` with the disturbance's forces ``force_p, force_d`` [N] given.

    The integrator evaluates :func:`_disturbance_forces` once per stage time
    (RK4's middle stages share theirs), or once per sample when the
    disturbance does not oscillate; they are read only if ``disturbance_on``.
    """
    m11, m12, m22, h = mass_from_inertias(inertias, cos_d, sin_d)
    # angle-sum identities: two trig calls fewer per evaluation
    cos_a = cos_p * cos_d - sin_p * sin_d
    sin_a = sin_p * cos_d + cos_p * sin_d
    tau_p, tau_d = _finger_torques(
        x0, x1, x2, x3, h, cos_p, sin_p, cos_a, sin_a, u, urow, p, row
    )
    if disturbance_on:
        tau_p, tau_d = _add_disturbance(tau_p, tau_d, force_p, force_d, cos_d, p, row)
    inverse_mass = p[row, P_INVERSE_MASS]
    # a fixed object (inverse mass 0) stays where its slide coordinate puts it
    object_rate = x5 if inverse_mass != 0.0 else 0.0
    push = 0.0  # contact force on the disk along its slide [N]
    if (proximal_near or distal_near) and p[row, P_HAS_OBJECT] != 0.0:
        contact = link_contacts(
            cos_p,
            sin_p,
            cos_a,
            sin_a,
            x2,
            x3,
            x4,
            object_rate,
            p,
            row,
            False,
            proximal_near,
            distal_near,
        )
        load_p, load_d, push = contact_load(contact, cos_p, sin_p, cos_a, sin_a, p, row)
        tau_p += load_p
        tau_d += load_d
    object_accel = _slide_acceleration(push, x4, x5, inverse_mass, p, row)
    qdd_p, qdd_d = _joint_accelerations(m11, m12, m22, tau_p, tau_d)
    return x2, x3, qdd_p, qdd_d, object_rate, object_accel


@_inline
def contact_load(contact, cos_p, sin_p, cos_a, sin_a, p, row):
    """``(τ_p, τ_d, push)`` of a :func:`link_contacts` result: joint torques [N·m], slide force [N].

    ``τ = Jᵀ F`` at each contact point plus the friction moments on each link;
    the reaction pushes the disk along its slide.
    """
    _, fx_p, fy_p, _, a_p, m_p, _, fx_d, fy_d, _, a_d, m_d = contact
    tip_force_d = a_d * (-sin_a * fx_d + cos_a * fy_d) + m_d
    tau_p = (
        a_p * (-sin_p * fx_p + cos_p * fy_p)
        + m_p
        + p[row, P_L_P] * (-sin_p * fx_d + cos_p * fy_d)
        + tip_force_d
    )
    push = -((fx_p + fx_d) * p[row, P_SLIDE_X] + (fy_p + fy_d) * p[row, P_SLIDE_Y])
    return tau_p, tip_force_d, push


@_inline
def _rotate(cos_a, sin_a, delta):
    """``(cos(a + delta), sin(a + delta))`` from those of ``a``.

    RK4's stages move the angles by a small ``delta``; a Taylor series to the
    ``delta⁸`` term is exact to double precision for ``|delta| < 0.05`` rad and
    costs a dozen flops where ``sin`` and ``cos`` would cost far more.
    """
    if abs(delta) < 0.05:
        d2 = delta * delta
        sin_delta = delta * (1.0 - d2 / 6.0 * (1.0 - d2 / 20.0 * (1.0 - d2 / 42.0)))
        cos_delta = 1.0 - d2 / 2.0 * (
            1.0 - d2 / 12.0 * (1.0 - d2 / 30.0 * (1.0 - d2 / 56.0))
        )
    else:
        sin_delta = math.sin(delta)
        cos_delta = math.cos(delta)
    return cos_a * cos_delta - sin_a * sin_delta, sin_a * cos_delta + cos_a * sin_delta


#: [m] extra clearance the broad phase demands before it skips the contact law
BROAD_PHASE_MARGIN = 2e-4
#: [rad/s²] acceleration bound the broad phase allows for within one step (apart
#: from the object the springs and a 10 N tendon give about 2e4)
BROAD_PHASE_ACCELERATION = 1e5


@_inline
def _near_object(y2, y3, y4, y5, cos_p, sin_p, cos_a, sin_a, p, row, dt):
    """``(proximal, distal)``: whether each link may reach the disk within a step of ``dt``.

    A conservative test: a link is clear when the distance between its centre
    line and the disk, less the pad and the radius, exceeds what any point of
    the finger or the disk can travel in the step: twice the distance at the
    current speeds, plus what an acceleration of :data:`BROAD_PHASE_ACCELERATION`
    adds, plus :data:`BROAD_PHASE_MARGIN`.
    """
    if p[row, P_HAS_OBJECT] == 0.0:
        return False, False
    l_p = p[row, P_L_P]
    l_d = p[row, P_L_D]
    cx = p[row, P_CENTER_X] + y4 * p[row, P_SLIDE_X]
    cy = p[row, P_CENTER_Y] + y4 * p[row, P_SLIDE_Y]
    reach = p[row, P_RADIUS] + p[row, P_PAD_RADIUS]
    # twice the first-order motion, the second-order motion, and a margin
    travel = (
        2.0 * dt * ((abs(y2) + abs(y3)) * (l_p + l_d) + abs(y5))
        + BROAD_PHASE_ACCELERATION * dt * dt * (l_p + l_d)
        + BROAD_PHASE_MARGIN
    )
    limit = (reach + travel) * (reach + travel)
    a = min(max(cx * cos_p + cy * sin_p, 0.0), l_p)
    dx = a * cos_p - cx
    dy = a * sin_p - cy
    proximal = dx * dx + dy * dy < limit
    kx = l_p * cos_p
    ky = l_p * sin_p
    a = min(max((cx - kx) * cos_a + (cy - ky) * sin_a, 0.0), l_d)
    dx = kx + a * cos_a - cx
    dy = ky + a * sin_a - cy
    distal = dx * dx + dy * dy < limit
    return proximal, distal


@_inline
def _derivative_at(t, y, trig, u, ur, p, row, on, force, near_p, near_d, inertias):
    """:func:`derivative_trig` at a state 6-tuple ``y``, ``trig = (cos q_p, sin q_p, cos q_d, sin q_d)``.

    ``force`` is the disturbance's ``(F_p, F_d)`` [N] at ``t`` (read if
    ``on``), ``inertias`` the sample's :func:`link_inertias`.
    """
    y0, y1, y2, y3, y4, y5 = y
    cp, sp, cd, sd = trig
    fp, fd = force
    return _derivative_forced(
        t,
        y0,
        y1,
        y2,
        y3,
        y4,
        y5,
        cp,
        sp,
        cd,
        sd,
        u,
        ur,
        p,
        row,
        on,
        fp,
        fd,
        near_p,
        near_d,
        inertias,
    )


@_inline
def _rk4_stage(
    t, y, k, offset, trig, rotate_p, u, ur, p, row, on, force, near_p, near_d, inertias
):
    """One inner RK4 evaluation: ``ẋ`` at time ``t`` [s] and state ``y + offset · k``.

    ``offset`` [s] is ``dt/2`` or ``dt``. The stage's sines and cosines are
    ``trig`` (the step start's, in :func:`_derivative_at`'s layout) rotated by
    ``offset · k``; those of ``q_p`` only when ``rotate_p`` (otherwise nothing
    reads them but a zero force).
    """
    cp, sp, cd, sd = trig
    cps, sps = _rotate(cp, sp, offset * k[0]) if rotate_p else (cp, sp)
    cds, sds = _rotate(cd, sd, offset * k[1])
    stage = (
        y[0] + offset * k[0],
        y[1] + offset * k[1],
        y[2] + offset * k[2],
        y[3] + offset * k[3],
        y[4] + offset * k[4],
        y[5] + offset * k[5],
    )
    return _derivative_at(
        t,
        stage,
        (cps, sps, cds, sds),
        u,
        ur,
        p,
        row,
        on,
        force,
        near_p,
        near_d,
        inertias,
    )


@_inline
def _rk4_combine(y, a, b, c, d, sixth):
    """The state 6-tuple after an RK4 step: ``y + (dt/6)(a + 2 (b + c) + d)``, ``sixth = dt / 6``."""
    return (
        y[0] + sixth * (a[0] + 2.0 * (b[0] + c[0]) + d[0]),
        y[1] + sixth * (a[1] + 2.0 * (b[1] + c[1]) + d[1]),
        y[2] + sixth * (a[2] + 2.0 * (b[2] + c[2]) + d[2]),
        y[3] + sixth * (a[3] + 2.0 * (b[3] + c[3]) + d[3]),
        y[4] + sixth * (a[4] + 2.0 * (b[4] + c[4]) + d[4]),
        y[5] + sixth * (a[5] + 2.0 * (b[5] + c[5]) + d[5]),
    )


@_inline
def _within_bounds(y0, y1, y2, y3, y4, y5):
    """Whether a state is inside the divergence bounds (``MAX_*``); NaN is not."""
    # NaN fails every comparison, so "not within bounds" also catches it
    return (
        abs(y0) < MAX_ANGLE
        and abs(y1) < MAX_ANGLE
        and abs(y2) < MAX_RATE
        and abs(y3) < MAX_RATE
        and abs(y4) < MAX_DISPLACEMENT
        and abs(y5) < MAX_SPEED
    )


@_jit
def _rk4_sample(x, u, p, t0, dt, n_steps, out, status, i):
    """Advance sample ``i`` of ``x`` ``n_steps`` RK4 steps of ``dt`` [s] from ``t0`` into ``out[i]``.

    Sets ``status[i]``: :data:`STATUS_DIVERGED` (keeping the last good state)
    if the state leaves the bounds, else :data:`STATUS_OK`.
    """
    row = i if p.shape[0] > 1 else 0
    ur = i if u.shape[0] > 1 else 0
    y0, y1, y2, y3, y4, y5 = x[i, 0], x[i, 1], x[i, 2], x[i, 3], x[i, 4], x[i, 5]
    h = 0.5 * dt
    sixth = dt / 6.0
    ok = True
    # the stage angles of q_p matter only to the contact law and the fingertip
    # force; a zero force times a stale sine or cosine is still exactly zero
    tip_force = u[ur, 3] != 0.0 or u[ur, 4] != 0.0
    # the mass matrix's constants once, not at each evaluation (the calls of
    # the contact law between evaluations keep the compiler from hoisting them)
    m = link_inertias(p, row)
    # a disturbance that does not oscillate has constant forces: no sine per
    # evaluation (wave 0 gives offset + amplitude · 0, the forces a zero
    # amplitude gives whatever the sine, up to the sign of a zero force)
    waving = p[row, P_DIST_AMPLITUDE_P] != 0.0 or p[row, P_DIST_AMPLITUDE_D] != 0.0
    steady = (
        p[row, P_DIST_OFFSET_P] + p[row, P_DIST_AMPLITUDE_P] * 0.0,
        p[row, P_DIST_OFFSET_D] + p[row, P_DIST_AMPLITUDE_D] * 0.0,
    )
    for step in range(n_steps):
        t = t0 + step * dt
        on = t + h >= p[row, P_DIST_START]
        force_a = force_b = force_d = steady
        if on and waving:  # once per stage time: the middle stages share t + h
            force_a = _disturbance_forces(t, p, row)
            force_b = _disturbance_forces(t + h, p, row)
            force_d = _disturbance_forces(t + dt, p, row)
        # exact sines and cosines once per step; the stages rotate them
        cp, sp, cd, sd = math.cos(y0), math.sin(y0), math.cos(y1), math.sin(y1)
        near_p, near_d = _near_object(
            y2, y3, y4, y5, cp, sp, cp * cd - sp * sd, sp * cd + cp * sd, p, row, dt
        )
        y = (y0, y1, y2, y3, y4, y5)
        trig = (cp, sp, cd, sd)
        a = _derivative_at(t, y, trig, u, ur, p, row, on, force_a, near_p, near_d, m)
        rotate_p = tip_force or near_p or near_d
        b = _rk4_stage(
            t + h, y, a, h, trig, rotate_p, u, ur, p, row, on, force_b, near_p,
            near_d, m,
        )  # fmt: skip
        c = _rk4_stage(
            t + h, y, b, h, trig, rotate_p, u, ur, p, row, on, force_b, near_p,
            near_d, m,
        )  # fmt: skip
        d = _rk4_stage(
            t + dt, y, c, dt, trig, rotate_p, u, ur, p, row, on, force_d, near_p,
            near_d, m,
        )  # fmt: skip
        n0, n1, n2, n3, n4, n5 = _rk4_combine(y, a, b, c, d, sixth)
        if not _within_bounds(n0, n1, n2, n3, n4, n5):
            ok = False
            break
        y0, y1, y2, y3, y4, y5 = n0, n1, n2, n3, n4, n5
    out[i, 0], out[i, 1], out[i, 2] = y0, y1, y2
    out[i, 3], out[i, 4], out[i, 5] = y3, y4, y5
    status[i] = STATUS_OK if ok else STATUS_DIVERGED


@_jit
def advance(x, u, p, t0, dt, n_steps, out, status, i):
    """Advance sample ``i`` unless it has already diverged (then copy it)."""
    if status[i] == STATUS_OK:
        _rk4_sample(x, u, p, t0, dt, n_steps, out, status, i)
    else:
        for k in range(N_STATES):
            out[i, k] = x[i, k]


@_jit
def check_shapes(x, u, p, out, status):
    """Refuse arrays that would make the loops read or write out of bounds."""
    n = x.shape[0]
    if x.shape[1] != N_STATES or out.shape[0] != n or out.shape[1] != N_STATES:
        raise ValueError("x and out must have shape (N, 6)")
    if u.shape[1] != N_INPUTS or (u.shape[0] != 1 and u.shape[0] != n):
        raise ValueError(
            "u must have shape (1, 5) or (N, 5): 1 or N rows, one per sample"
        )
    if p.shape[1] != N_PARAMS or (p.shape[0] != 1 and p.shape[0] != n):
        raise ValueError(
            "p must have shape (1, P) or (N, P): 1 or N rows, one per sample"
        )
    if status.shape[0] != n:
        raise ValueError("status must have one entry per sample")


@_jit
def rk4_serial(x, u, p, t0, dt, n_steps, out, status):
    """Advance every sample ``n_steps`` RK4 steps of ``dt`` with ``u`` held (serial).

    A sample whose state would leave the bounds (or become NaN) keeps its last
    good state and gets ``status = STATUS_DIVERGED``. Samples already flagged on
    entry are left untouched.

    Raises:
        ValueError: If the array shapes do not match (see :func:`check_shapes`).
    """
    check_shapes(x, u, p, out, status)
    for i in range(x.shape[0]):
        advance(x, u, p, t0, dt, n_steps, out, status, i)


@numba.njit(cache=True, parallel=True, nogil=True)
def rk4_parallel(x, u, p, t0, dt, n_steps, out, status):
    """As :func:`rk4_serial`, with samples spread over threads."""
    check_shapes(x, u, p, out, status)
    for j in numba.prange(x.shape[0]):
        # prange's index is unsigned; keep row arithmetic integral
        advance(x, u, p, t0, dt, n_steps, out, status, np.int64(j))


@_jit
def derivative_batch(t, x, u, p, out):
    """``ẋ`` for every sample, shape ``(N, N_STATES)`` written into ``out``."""
    for i in range(x.shape[0]):
        row = i if p.shape[0] > 1 else 0
        urow = i if u.shape[0] > 1 else 0
        on = t >= p[row, P_DIST_START]
        d = derivative(
            t, x[i, 0], x[i, 1], x[i, 2], x[i, 3], x[i, 4], x[i, 5], u, urow, p, row, on
        )
        for k in range(N_STATES):
            out[i, k] = d[k]


@_jit
def contact_one(x, p, out, i):
    """Contact outputs of sample ``i`` into ``out[i]`` (see :func:`contact_batch`)."""
    row = i if p.shape[0] > 1 else 0
    if p[row, P_HAS_OBJECT] == 0.0:
        for k in range(N_CONTACT_OUTPUTS):
            out[i, k] = 0.0
        out[i, C_PENETRATION] = -np.inf
        out[i, CONTACT_PER_LINK + C_PENETRATION] = -np.inf
        return
    angle = x[i, 0] + x[i, 1]
    object_rate = x[i, 5] if p[row, P_INVERSE_MASS] != 0.0 else 0.0
    c = link_contacts(
        math.cos(x[i, 0]),
        math.sin(x[i, 0]),
        math.cos(angle),
        math.sin(angle),
        x[i, 2],
        x[i, 3],
        x[i, 4],
        object_rate,
        p,
        row,
        True,
    )
    for k in range(N_CONTACT_OUTPUTS):
        out[i, k] = c[k]


@_jit
def contact_batch(x, p, out):
    """Contact outputs of both links for every sample, ``(N, N_CONTACT_OUTPUTS)``.

    Columns: see :data:`N_CONTACT_OUTPUTS`. Forces are zero and penetrations
    ``-inf`` without an object.
    """
    for i in range(x.shape[0]):
        contact_one(x, p, out, i)


def empty_status(n: int) -> np.ndarray:
    """A fresh all-OK status vector for ``n`` samples."""
    return np.zeros(n, dtype=np.int8)
