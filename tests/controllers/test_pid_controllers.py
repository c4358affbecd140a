from dataclasses import replace

import numpy as np
import pytest

from funnelgrasp.controllers import (
    FIG2_TARGET,
    ContactForceController,
    GraspApproachController,
    TendonActuation,
)
from funnelgrasp.plant import (
    DiskObject,
    Disturbance,
    FingerModel,
    FingerPlant,
    ForceSensor,
)
from funnelgrasp.sim import simulate


def _hold(controller, plant, duration, control_dt=1e-3, x0=None, sensor=None, seed=0):
    x0 = [*plant.params.q_rest, 0.0, 0.0] if x0 is None else x0
    return simulate(
        plant, controller, x0, duration, control_dt=control_dt, sensor=sensor, seed=seed
    )


def test_integral_action_removes_the_steady_error_of_a_constant_disturbance():
    """τ_e unknown to the controller: PD keeps an offset, the PID's decays (about K_cp/K_ci)."""
    plant = FingerPlant(disturbance=Disturbance(offset=(0.05, -0.03)))
    target = (0.7, 1.3)
    results = {}
    for name, k_ci in (("pd", 0.0), ("pid", 1.0)):
        controller = GraspApproachController(target=target, duration=0.2, K_ci=k_ci)
        results[name] = _hold(controller, plant, 20.0)
    offset = np.abs(results["pd"].q[-1] - target).max()
    remaining = np.abs(results["pid"].q[-1] - target).max()
    assert offset > 1e-3  # what the P gain leaves: about τ_e / K_cp
    assert remaining < 0.05 * offset  # after 20 s ≈ 3.4 K_cp/K_ci time constants
    # the integrator converged to what the disturbance needs (the observer's bias included)
    model = FingerModel()
    tau_e = model.disturbance_jacobian(np.array(target)).T @ np.array([0.05, -0.03])
    expected = GraspApproachController().integrator_equilibrium(tau_e)
    np.testing.assert_allclose(
        results["pid"].internals["integrator"][-2],
        expected,
        atol=0.03 * np.abs(expected).max(),
    )
    # and the observer's velocity estimate is biased at rest, as the docstring says
    bias = -tau_e / (plant.params.damping + 5.8 / 500.0)
    np.testing.assert_allclose(
        results["pid"].internals["qdot_hat"][-2], bias, atol=0.03 * np.abs(bias).max()
    )


@pytest.mark.parametrize("action_mode", ["tendon", "joint_torque"])
@pytest.mark.parametrize("stiffness", [5e3, 2e4, 8e4])
def test_force_controller_settles_on_an_object_of_unknown_stiffness(
    stiffness, action_mode
):
    model = FingerModel()
    q0 = model.static_equilibrium(1.5)
    tip = model.fingertip_position(q0)
    direction = model.fingertip_jacobian(q0)[:, 0]
    direction /= np.linalg.norm(direction)
    disk = DiskObject(contact_stiffness=stiffness, friction=0.6)
    center = tip + (disk.radius + disk.pad_radius) * direction
    plant = FingerPlant(obj=replace(disk, center=tuple(center)))
    controller = ContactForceController(force_reference=0.3)
    result = _hold(
        controller, plant, 3.0, x0=[*q0, 0.0, 0.0], sensor=ForceSensor(noise_std=0.005)
    )
    final = result.contact_force[-500:]
    assert abs(final.mean() - 0.3) < 0.01
    assert np.all(np.abs(final - 0.3) < 0.03)
    assert np.all(result.inputs[:-1, 0] >= 0.0)


def test_tendon_mode_never_pushes_and_its_integrators_stay_bounded():
    """A target below the rest pose needs a pushing tendon; the controller must not wind up."""
    plant = FingerPlant()
    unreachable = (
        0.0,
        0.6,
    )  # flexion below q_rest: only a negative tension could hold it
    controller = GraspApproachController(
        target=unreachable, duration=0.2, action_mode="tendon"
    )
    result = _hold(controller, plant, 10.0)
    tension = result.inputs[:-1, 0]
    assert np.all(tension >= 0.0)
    integrator = result.internals["integrator"][:-1]
    assert np.abs(integrator).max() < 0.5 * controller.integrator_limit
    np.testing.assert_allclose(
        integrator[-1], integrator[5000], atol=1e-9
    )  # not growing


def test_a_projected_joint_space_pid_would_wind_up():
    """The same run with the plain projection (no guard) drives ε into its clamp."""
    plant = FingerPlant()
    controller = GraspApproachController(
        target=(0.0, 0.6), duration=0.2, action_mode="tendon", anti_windup=False
    )
    result = _hold(controller, plant, 10.0)
    integrator = result.internals["integrator"][:-1]
    assert np.abs(integrator).max() >= 0.999 * controller.integrator_limit


def test_tendon_mode_reaches_the_nearest_reachable_target():
    plant = FingerPlant()
    tendon = TendonActuation(plant.params)
    target, tension = tendon.nearest_reachable(FIG2_TARGET)
    assert tendon.is_reachable(target)
    assert not tendon.is_reachable(FIG2_TARGET)
    # the nearest point: no tension on a fine grid does better
    grid = np.linspace(0.0, tendon.tension_max, 20001)
    distances = np.linalg.norm(
        tendon.equilibrium(grid) - np.asarray(FIG2_TARGET), axis=1
    )
    assert np.linalg.norm(target - np.asarray(FIG2_TARGET)) <= distances.min() + 1e-9
    controller = GraspApproachController(target=target, action_mode="tendon")
    result = _hold(controller, plant, 8.0)
    assert np.abs(result.q[-1] - target).max() < 2e-3
    np.testing.assert_allclose(result.inputs[-2, 0], tension, rtol=0.02)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"K_cp": -1.0}, r"K_cp must be non-negative and finite \[N·m/rad\], got -1.0"),
        ({"K_cd": np.nan}, r"K_cd must be non-negative and finite"),
        (
            {"K_ci": [1.0, 2.0, 3.0]},
            r"K_ci must be a scalar, 2 values or a 2x2 diagonal",
        ),
        ({"duration": 0.0}, r"duration must be positive and finite \[s\], got 0.0"),
        ({"target": [1.0]}, r"target must be finite with shape"),
        ({"action_mode": "motor"}, "action_mode must be one of"),
        ({"estimator": "kalman"}, "estimator must be 'observer', 'numdiff'"),
    ],
)
def test_bad_approach_gains_are_rejected(kwargs, match):
    with pytest.raises(ValueError, match=match):
        GraspApproachController(**kwargs)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"K_fp": -0.1}, r"K_fp must be non-negative"),
        ({"K_fi": np.inf}, r"K_fi must be"),
        (
            {"force_reference": -0.2},
            r"force_reference must be non-negative and finite \[N\]",
        ),
    ],
)
def test_bad_force_gains_are_rejected(kwargs, match):
    with pytest.raises(ValueError, match=match):
        ContactForceController(**kwargs)


def test_controllers_are_batched():
    plant = FingerPlant()
    x0 = np.array([[*plant.params.q_rest, 0, 0], [0.5, 1.2, 0, 0]])
    controller = GraspApproachController(target=[[0.6, 1.2], [0.7, 1.3]], duration=0.5)
    result = simulate(plant, controller, x0, 1.0)
    assert result.internals["integrator"].shape == (1001, 2, 2)
    np.testing.assert_allclose(result.q[-1], [[0.6, 1.2], [0.7, 1.3]], atol=5e-3)


def test_joint_torque_anti_windup_keeps_the_integrator_small():
    """A torque bound too small for the target: the integrator stops at the bound."""
    controller = GraspApproachController(
        target=(1.5, 2.0), duration=0.2, action_bound=0.05
    )
    result = _hold(controller, FingerPlant(), 5.0)
    assert np.all(np.abs(result.inputs[:-1, 1:3]) <= 0.05 + 1e-12)
    integrator = result.internals["integrator"][:-1]
    assert np.abs(integrator).max() < 0.01 * controller.integrator_limit


def test_integrator_equilibrium_is_only_claimed_in_joint_torque_mode():
    with pytest.raises(ValueError, match="joint_torque mode only"):
        GraspApproachController(action_mode="tendon").integrator_equilibrium([0.0, 0.0])


def test_internals_hold_the_closed_loop_errors():
    controller = GraspApproachController(target=(0.6, 1.2), duration=0.5)
    result = _hold(controller, FingerPlant(), 0.2)
    np.testing.assert_allclose(
        result.internals["tracking_error"][:-1],
        result.measured_q[:-1] - result.internals["q_ref"][:-1],
    )


def test_take_over_is_bumpless_in_tendon_mode() -> None:
    """A controller that takes over starts from the previous tension and velocity estimate."""
    from funnelgrasp.controllers import ManipulationController
    from funnelgrasp.sim.closed_loop import Measurement
    from funnelgrasp.tasks import nominal_object

    model = FingerModel()
    # the GAC asks for a pose just past the object (it touches at 1.5 N): its
    # integrator winds the tension up against the object, far above the
    # spring compensation a fresh controller starts from
    gac = GraspApproachController(
        target=model.static_equilibrium(1.6), duration=0.5, action_mode="tendon"
    )
    plant = FingerPlant(obj=nominal_object())
    result = simulate(
        plant, gac, [*model.static_equilibrium(1.2), 0, 0, 0, 0], 1.0, seed=0
    )
    held = Measurement(
        result.measured_q[-2][None, :], result.measured_contact_force[-2:-1]
    )
    t, previous = float(result.time[-2]), float(result.actions[-2, 0])
    fresh, handed = (ManipulationController(target=0.0) for _ in range(2))
    for controller in (fresh, handed):
        controller.reset(t, held)
    handed.take_over(gac, held)
    np.testing.assert_allclose(handed.estimator.velocity, gac.estimator.velocity)
    assert previous - float(fresh.update(t + 1e-3, held)[0]) > 5.0  # measured 8.0 N
    # what is left is the manipulation's own damping of the carried estimate (0.2 N)
    assert abs(float(handed.update(t + 1e-3, held)[0]) - previous) < 0.3


def test_a_force_filter_holds_the_force_at_ten_times_the_noise() -> None:
    """The stabilize task with 0.1 N of force noise: raw force feedback turns the noise
    into tension noise and misses the 0.05 N tolerance; a 0.1 s filter meets it."""
    from funnelgrasp.experiments.evaluate import make_env
    from funnelgrasp.sim.closed_loop import Measurement

    env = make_env("stabilize", noise_scale=10.0)

    def successes(time_constant: float) -> int:
        count = 0
        for seed in range(5):
            obs, _ = env.reset(seed=seed)
            controller = ContactForceController(
                force_reference=float(obs[3]),
                action_mode="tendon",
                force_time_constant=time_constant,
            )
            controller.reset(0.0, Measurement(obs[None, 0:2].astype(float), obs[2:3]))
            for k in range(3000):
                measurement = Measurement(
                    obs[None, 0:2].astype(float), obs[2:3].astype(float)
                )
                action = np.asarray(
                    controller.update(k * 1e-3, measurement), np.float32
                )
                obs, _, terminated, truncated, info = env.step(action.reshape(1))
                if terminated or truncated:
                    break
            count += info["termination_reason"] == "success"
        return count

    assert successes(0.1) >= 4
    assert successes(0.0) <= 1
    with pytest.raises(ValueError, match=r"force_time_constant.*\[s\]"):
        ContactForceController(force_time_constant=-0.1)
