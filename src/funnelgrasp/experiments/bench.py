"""Speed of the plant kernel, as ratios against ``solve_ivp`` in the same process.

Absolute times on a shared machine are noise, so every figure comes with a
reference measured in the same run: a per-sample ``scipy.integrate.solve_ivp``
loop on the numpy model at comparable accuracy (docs/design.md, section 6). Nothing here is a
test: speed is reported, never asserted.
"""

from __future__ import annotations

import importlib.util
import platform
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy.integrate import solve_ivp

from funnelgrasp.options import option
from funnelgrasp.plant import DiskObject, FingerPlant, contact_state, kernel
from funnelgrasp.results import prepare_output, write_json
from funnelgrasp.sim.integrators import (
    DEFAULT_PHYSICS_DT,
    PiecewiseConstantInput,
    integrate,
    reference_rhs,
    rk4_step,
)

__all__ = [
    "BENCHMARKS",
    "BenchConfig",
    "format_closed_loop_report",
    "format_env_report",
    "format_report",
    "run_bench",
    "run_closed_loop_benchmark",
    "run_env_benchmark",
    "run_plant_benchmark",
]

X0 = (0.4, 1.1, 0.5, -0.5, 0.0, 0.0)
#: [N] tendon tension held in the timed runs
TENSION = 2.5


def _best_time(func: Callable[[], object], repeats: int) -> float:
    """Smallest wall time of ``repeats`` calls [s] (the least disturbed one)."""
    return min(_timings(func, repeats))


def _pressing_state(plant: FingerPlant) -> npt.NDArray[np.float64]:
    """The state after 1 s of pulling at :data:`TENSION` (pressing on any disk)."""
    inputs = PiecewiseConstantInput.constant([TENSION, 0.0, 0.0, 0.0, 0.0])
    states, _ = integrate(plant, X0, [0.0, 1.0], inputs)
    return states[-1]


def _inputs() -> npt.NDArray[np.float64]:
    u = np.zeros((1, kernel.N_INPUTS))
    u[0, 0] = TENSION
    return u


def _rk4_rate(
    plant: FingerPlant,
    x0: npt.NDArray[np.float64],
    batch: int,
    target_steps: float,
    repeats: int,
) -> float:
    """Finger-steps per second of batched RK4 at the default step."""
    x = np.tile(x0, (batch, 1))
    u, p = _inputs(), plant.pack()[None, :]
    status = kernel.empty_status(batch)
    out = np.empty_like(x)
    n_steps = max(1, int(target_steps // batch))
    rk4_step(x, u, p, 0.0, DEFAULT_PHYSICS_DT, 1, status, out)  # compile / warm up
    seconds = _best_time(
        lambda: rk4_step(x, u, p, 0.0, DEFAULT_PHYSICS_DT, n_steps, status, out),
        repeats,
    )
    return batch * n_steps / seconds


def _single_call_times(
    plant: FingerPlant, x0: npt.NDArray[np.float64], calls: int, repeats: int
) -> tuple[float, float]:
    """Seconds per one-step, one-finger call: through ``rk4_step`` and the raw kernel."""
    x = x0[None, :].copy()
    u, p = _inputs(), plant.pack()[None, :]
    status = kernel.empty_status(1)

    def checked() -> None:
        for _ in range(calls):
            rk4_step(x, u, p, 0.0, DEFAULT_PHYSICS_DT, 1, status, x)

    def raw() -> None:
        for _ in range(calls):
            kernel.rk4_serial(x, u, p, 0.0, DEFAULT_PHYSICS_DT, 1, x, status)

    checked()
    raw()
    return _best_time(checked, repeats) / calls, _best_time(raw, repeats) / calls


def _solve_ivp_rate(plant: FingerPlant, samples: int, horizon: float) -> float:
    """Simulated finger-seconds per wall second of a per-sample solve_ivp loop."""
    u = np.array([1.0, 0.0, 0.0, 0.0, 0.0])
    start = time.perf_counter()
    for _ in range(samples):
        solve_ivp(
            reference_rhs,
            (0.0, horizon),
            np.array(X0),
            method="DOP853",
            rtol=1e-9,
            atol=1e-11,
            args=(u, plant),
        )
    return samples * horizon / (time.perf_counter() - start)


def _plant_config(
    batches: tuple[int, ...], quick: bool, repeats: int, target: float
) -> dict[str, Any]:
    """The plant benchmark's settings and the machine, for its report."""
    return {
        "dt": DEFAULT_PHYSICS_DT,
        "batches": list(batches),
        "quick": quick,
        "repeats": repeats,
        "target_steps": target,
        "parallel_threshold": kernel.PARALLEL_THRESHOLD,
        "machine": platform.machine(),
        "python": platform.python_version(),
    }


def _rk4_rows(
    plants: dict[str, FingerPlant],
    starts: dict[str, npt.NDArray[np.float64]],
    batches: tuple[int, ...],
    target: float,
    repeats: int,
    reference_rate: float,
) -> list[dict[str, Any]]:
    """Batched RK4's finger-steps per second per plant and batch, and the ratio to solve_ivp.

    Args:
        plants: The plants to time, by name.
        starts: Each plant's start state.
        batches: Batch sizes to time.
        target: Finger-steps per timed call.
        repeats: Timed calls (the fastest counts).
        reference_rate: The ``solve_ivp`` loop's simulated seconds per wall second.
    """
    rows = []
    for name, plant in plants.items():
        for batch in batches:
            rate = _rk4_rate(plant, starts[name], batch, target, repeats)
            rows.append(
                {
                    "plant": name,
                    "batch": batch,
                    "steps_per_second": rate,
                    "ratio_to_solve_ivp": rate * DEFAULT_PHYSICS_DT / reference_rate,
                }
            )
    return rows


def _single_step_reports(
    plants: dict[str, FingerPlant],
    starts: dict[str, npt.NDArray[np.float64]],
    calls: int,
    repeats: int,
) -> tuple[dict[str, float], dict[str, float]]:
    """Microseconds per one-step, one-finger call per plant: through ``rk4_step``, raw kernel."""
    checked_us: dict[str, float] = {}
    raw_us: dict[str, float] = {}
    for name, plant in plants.items():
        checked, raw = _single_call_times(plant, starts[name], calls, repeats)
        checked_us[name] = 1e6 * checked
        raw_us[name] = 1e6 * raw
    return checked_us, raw_us


def run_plant_benchmark(
    batches: tuple[int, ...] = (1, 100, 10_000, 100_000),
    quick: bool = False,
) -> dict[str, Any]:
    """Measure the kernel and return a JSON-ready report.

    Args:
        batches: Batch sizes to time.
        quick: Fewer steps and repeats (a smoke run, noisier figures).

    Returns:
        ``{"config", "rk4", "single_step_us", "solve_ivp", ...}``; rates are
        finger-steps per second at ``dt = DEFAULT_PHYSICS_DT`` and ratios divide
        simulated seconds per wall second by the ``solve_ivp`` loop's.
    """
    target, repeats = (2e5, 2) if quick else (2e6, 5)
    plants = {"free": FingerPlant(), "object": FingerPlant(obj=DiskObject(mass=0.05))}
    # start where the tendon has pulled the fingertip onto the disk, so that the
    # object rows time the contact law and not only the distance check
    starts = {name: _pressing_state(plant) for name, plant in plants.items()}
    reference_rate = _solve_ivp_rate(
        plants["free"], samples=3 if quick else 10, horizon=0.05
    )
    report: dict[str, Any] = {
        "config": _plant_config(batches, quick, repeats, target),
        "solve_ivp": {
            "method": "DOP853",
            "rtol": 1e-9,
            "atol": 1e-11,
            "simulated_seconds_per_second": reference_rate,
        },
        "rk4": _rk4_rows(plants, starts, batches, target, repeats, reference_rate),
    }
    checked_us, raw_us = _single_step_reports(
        plants, starts, 2_000 if quick else 20_000, repeats
    )
    report["single_step_us"] = checked_us
    report["single_step_raw_kernel_us"] = raw_us
    report["in_contact"] = {
        name: bool(contact_state(plant, starts[name]).normal_force.max() > 0)
        for name, plant in plants.items()
    }
    return report


def format_report(report: dict[str, Any]) -> str:
    """A plain-text table of :func:`run_plant_benchmark`'s report."""
    lines = [f"{'plant':8} {'batch':>8} {'finger-steps/s':>15} {'x solve_ivp':>12}"]
    for row in report["rk4"]:
        lines.append(
            f"{row['plant']:8} {row['batch']:>8} {row['steps_per_second']:>15.3g}"
            f" {row['ratio_to_solve_ivp']:>12.3g}"
        )
    for name, micro in report["single_step_us"].items():
        raw = report["single_step_raw_kernel_us"][name]
        lines.append(
            f"one step of one finger from Python ({name}): {micro:.2f} us "
            f"through rk4_step, {raw:.2f} us calling the kernel"
        )
    return "\n".join(lines)


#: the env benchmark's workloads: what the actions are
WORKLOADS = {
    "constant": "half the tension's bound at every step (a gentle, smooth load)",
    "random": "uniformly random actions in the action space, resetting whenever "
    "an episode ends (what an exploring RL agent produces)",
}


def _actions(space: Any, workload: str, count: int, shape: tuple[int, ...] = ()) -> Any:
    """``count`` actions of ``workload`` for ``space``, drawn beforehand (seed 0).

    Drawn before the timing, so that the rate is the env's, not the sampler's.
    """
    import gymnasium as gym

    rng = np.random.default_rng(0)
    if isinstance(space, gym.spaces.Discrete):  # Acrobot-v1: torque -1, 0 or +1
        if workload == "constant":
            return np.full((count, *shape), 1, dtype=np.int64)
        return rng.integers(space.n, size=(count, *shape))
    low, high = space.low, space.high
    if workload == "constant":
        middle = np.full(low.shape, TENSION / 2, dtype=np.float32)
        return np.broadcast_to(middle, (count, *shape, *low.shape))
    return rng.uniform(low, high, size=(count, *shape, *low.shape)).astype(np.float32)


def _timings(func: Callable[[], object], repeats: int) -> list[float]:
    """Wall times of ``repeats`` calls [s]."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        func()
        times.append(time.perf_counter() - start)
    return times


def _stepping(env: Any, actions: Any) -> Callable[[], None]:
    """A run of ``len(actions)`` steps of a single env, resetting whenever an episode ends."""
    env.reset(seed=0)

    def run() -> None:
        for action in actions:
            *_, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                env.reset()

    run()  # warm up (and compile)
    return run


def _spread(values: list[float]) -> dict[str, float]:
    """Median, min and max."""
    return {
        "median": float(np.median(values)),
        "min": float(np.min(values)),
        "max": float(np.max(values)),
    }


def _vector_rates(
    num_envs: int, steps: int, repeats: int, workload: str, **kwargs: Any
) -> list[float]:
    """Env-steps per second of the native vector env (NEXT_STEP autoreset), per repeat."""
    import gymnasium as gym  # the ids are registered: funnelgrasp is imported

    venv = gym.make_vec(
        "UnderactuatedFinger-v0",
        num_envs=num_envs,
        vectorization_mode="vector_entry_point",
        **kwargs,
    )
    venv.reset(seed=0)
    actions = _actions(venv.single_action_space, workload, steps, (num_envs,))

    def run() -> None:
        for action in actions:
            venv.step(action)

    run()
    return [num_envs * steps / seconds for seconds in _timings(run, repeats)]


def run_env_benchmark(quick: bool = False) -> dict[str, Any]:
    """Single-env steps/s against ``Acrobot-v1`` and the vector env at 1024 envs.

    Under each of :data:`WORKLOADS`. The single envs and Acrobot-v1 are timed
    in turn within each repeat, so each repeat gives a ratio against a peer
    timed beside it; every figure is reported as its median, min and max over
    the repeats.

    Returns:
        ``{"config", "workloads", "acrobot_steps_per_second", "single", "vector"}``;
        ``acrobot_steps_per_second`` is the constant workload's median.
    """
    import gymnasium as gym  # the ids are registered: funnelgrasp is imported

    steps, repeats = (2_000, 2) if quick else (20_000, 5)
    vector_steps = 20 if quick else 200
    tasks = ("free", "approach", "full")
    single: list[dict[str, Any]] = []
    acrobot_rates: dict[str, list[float]] = {}
    for workload in WORKLOADS:
        acrobot = gym.make("Acrobot-v1")
        runs = {
            "acrobot": _stepping(
                acrobot, _actions(acrobot.action_space, workload, steps)
            )
        }
        for task in tasks:
            env = gym.make("UnderactuatedFinger-v0", task=task)
            runs[task] = _stepping(env, _actions(env.action_space, workload, steps))
        rates: dict[str, list[float]] = {name: [] for name in runs}
        for _ in range(repeats):  # in turn: each repeat's ratios compare neighbours
            for name, run in runs.items():
                rates[name].append(steps / _timings(run, 1)[0])
        acrobot_rates[workload] = rates["acrobot"]
        for task in tasks:
            ratios = [f / a for f, a in zip(rates[task], rates["acrobot"], strict=True)]
            single.append(
                {
                    "task": task,
                    "workload": workload,
                    "steps_per_second": float(np.median(rates[task])),
                    "ratio_to_acrobot": float(np.median(ratios)),
                    "steps_per_second_spread": _spread(rates[task]),
                    "ratio_to_acrobot_spread": _spread(ratios),
                }
            )
    vector = _vector_rows(vector_steps, repeats)
    return {
        "config": {
            "quick": quick,
            "steps": steps,
            "repeats": repeats,
            "vector_steps": vector_steps,
            "action_tension": TENSION / 2,
            "control_dt": 1e-3,
        },
        "workloads": WORKLOADS,
        "acrobot_steps_per_second": float(np.median(acrobot_rates["constant"])),
        "acrobot_steps_per_second_spread": {
            w: _spread(r) for w, r in acrobot_rates.items()
        },
        "single": single,
        "vector": vector,
    }


def _vector_rows(vector_steps: int, repeats: int) -> list[dict[str, Any]]:
    """The vector env's rate at 1024 envs, per workload, task and physics step."""
    vector = []
    for workload in WORKLOADS:
        for task, physics_dt in (
            ("free", DEFAULT_PHYSICS_DT),
            ("full", DEFAULT_PHYSICS_DT),
            ("full", 2.5e-4),
        ):
            rates = _vector_rates(
                1024, vector_steps, repeats, workload, task=task, physics_dt=physics_dt
            )
            vector.append(
                {
                    "task": task,
                    "workload": workload,
                    "num_envs": 1024,
                    "physics_dt": physics_dt,
                    "env_steps_per_second": float(np.median(rates)),
                    "env_steps_per_second_spread": _spread(rates),
                }
            )
    return vector


def format_env_report(report: dict[str, Any]) -> str:
    """A plain-text table of :func:`run_env_benchmark`'s report (median [min, max])."""
    repeats = report["config"]["repeats"]
    lines = [f"median [min, max] over {repeats} repeats; workloads:"]
    lines += [f"  {name}: {text}" for name, text in report["workloads"].items()]
    for workload, spread in report["acrobot_steps_per_second_spread"].items():
        lines.append(
            f"Acrobot-v1 through gym.make, {workload:8}: {spread['median']:.3g} "
            f"[{spread['min']:.3g}, {spread['max']:.3g}] steps/s"
        )
    for row in report["single"]:
        rate, ratio = row["steps_per_second_spread"], row["ratio_to_acrobot_spread"]
        lines.append(
            f"UnderactuatedFinger-v0 task={row['task']:8} {row['workload']:8} "
            f"{rate['median']:>9.3g} steps/s  x{ratio['median']:.2f} "
            f"[{ratio['min']:.2f}, {ratio['max']:.2f}] Acrobot"
        )
    for row in report["vector"]:
        rate = row["env_steps_per_second_spread"]
        lines.append(
            f"vector env x{row['num_envs']} task={row['task']:4} {row['workload']:8} "
            f"physics_dt={row['physics_dt']:.1e} s: {rate['median']:.3g} "
            f"[{rate['min']:.3g}, {rate['max']:.3g}] env-steps/s"
        )
    return "\n".join(lines)


def _loop_speed(
    analysis: Any,
    reference: Callable[[Any, np.ndarray], np.ndarray],
    radius: float,
    quick: bool,
) -> dict[str, Any]:
    """Sample-steps per second of one analysed batched loop, and the same loop under solve_ivp."""
    from funnelgrasp.funnels.montecarlo import shell_points

    batch, horizon, repeats = (1_000, 0.01, 2) if quick else (10_000, 0.05, 3)
    dt = 1e-5
    loop = analysis.loop
    w = shell_points(np.random.default_rng(0), batch, radius, "full", loop.n_states)
    x0 = analysis.lyapunov.x_of_w(w)
    loop.simulate(
        x0[:10], 10 * dt, dt
    )  # compile / warm up; no terminal set: no early stop
    seconds = _best_time(lambda: loop.simulate(x0, horizon, dt), repeats)
    steps = loop.simulate(x0, horizon, dt).steps
    rate = (
        float(steps.sum()) / seconds
    )  # a diverged sample stops early: count its steps
    ivp_samples, ivp_horizon = (2, 0.01) if quick else (5, 0.05)
    start = time.perf_counter()
    for k in range(ivp_samples):
        solve_ivp(
            lambda t, x: reference(loop, x),
            (0.0, ivp_horizon),
            x0[k],
            method="DOP853",
            rtol=1e-9,
            atol=1e-11,
        )
    ivp = ivp_samples * ivp_horizon / (time.perf_counter() - start)
    simulated = rate * dt  # simulated trajectory-seconds per wall second
    return {
        "config": {
            "batch": batch,
            "horizon_s": horizon,
            "dt_s": dt,
            "repeats": repeats,
            "shell_radius": radius,
            "solve_ivp_samples": ivp_samples,
            "machine": platform.platform(),
        },
        "sample_steps_per_second": rate,
        "seconds_for_1e4_trajectories_of_1s": 1e4 / simulated,
        "solve_ivp_simulated_seconds_per_second": ivp,
        "ratio_to_solve_ivp": simulated / ivp,
    }


def run_closed_loop_benchmark(quick: bool = False) -> dict[str, Any]:
    """The analysed closed loops (plant + controller + observer) batched, against solve_ivp.

    Theorem 1's loop (GAC, the top-level keys) starts on a shell of scaled
    radius 5 around its equilibrium, the stabilization loop (``"stabilize"``,
    the same keys; the finger pressing on the nominal object) on one of radius
    1, inside its domain. Each runs a fixed horizon at ``dt = 1e-5`` s (100 kHz;
    the terminal set is empty so no sample stops early). The reference
    integrates the same closed loop (its numpy statement) with a per-sample
    ``solve_ivp`` (DOP853, rtol 1e-9) over the same horizon.

    Returns:
        ``{"config", "sample_steps_per_second", "seconds_for_1e4_trajectories_of_1s",
        "solve_ivp_simulated_seconds_per_second", "ratio_to_solve_ivp", "stabilize"}``.
    """
    from funnelgrasp.funnels import approach_analysis, stabilization_analysis
    from funnelgrasp.funnels.closed_loop import reference_rates
    from funnelgrasp.funnels.stabilization import stabilization_reference_rates

    report = _loop_speed(approach_analysis(), reference_rates, 5.0, quick)
    report["stabilize"] = _loop_speed(
        stabilization_analysis(), stabilization_reference_rates, 1.0, quick
    )
    return report


def format_closed_loop_report(report: dict[str, Any]) -> str:
    """A plain-text summary of :func:`run_closed_loop_benchmark`."""
    lines = []
    for name, part in (
        ("plant + GAC + observer", report),
        (
            "stabilization, plant on an object + force controller + observer",
            report["stabilize"],
        ),
    ):
        lines.append(
            f"closed loop ({name}), batch {part['config']['batch']} at 100 kHz: "
            f"{part['sample_steps_per_second']:.3g} sample-steps/s, 1e4 trajectories of "
            f"1 s in {part['seconds_for_1e4_trajectories_of_1s']:.0f} s, "
            f"x{part['ratio_to_solve_ivp']:.3g} a per-sample solve_ivp loop"
        )
    return "\n".join(lines)


#: what ``funnelgrasp bench`` can measure
#: the trained agent the supervision benchmark batches too (if it is there)
SHIPPED_AGENT = (
    Path(__file__).resolve().parents[3] / "policies" / "ppo-full" / "best_model.zip"
)


def run_supervision_benchmark(quick: bool = False) -> dict[str, Any]:
    """Supervised episodes' env-steps per second, batched and one at a time, against Acrobot-v1.

    The funnel supervisor and the event switcher batched (an evaluation's
    256 episodes at once, and a study's 2048 through the same 256 fingers),
    the supervisor one episode at a time, the evaluation's episodes on the
    machine's two cores (a pool of two processes, each 256 at once) and the
    study's on the same pool (``compare``'s, each batching its pieces), and
    the shipped PPO agent batched (``policies/ppo-full``, where the checkout
    has it and SB3 is installed).

    The workload is an evaluation's: ``full``-task episodes with the default
    sensors from seeds 0, 1, …, each run to its end; an env-step is a step of
    an episode (the rows of ended episodes that wait for the batch's others
    are not counted). Per repeat, in turn: Acrobot-v1 through ``gym.make``
    (uniformly random actions, resets whenever an episode ends), each
    controller batched (:func:`~funnelgrasp.runner.run_episodes`, the
    evaluation's 256 episodes at once) and the supervisor one episode at a
    time (:func:`~funnelgrasp.runner.run_episode`: its own ``predict``'s row).

    Returns:
        ``{"config", "acrobot_steps_per_second", "rows"}``, each row a
        controller and a mode with its rate and ratio, median [min, max].
    """
    import gymnasium as gym  # the ids are registered: funnelgrasp is imported

    from funnelgrasp.experiments.evaluate import BATCH_SIZE

    episodes, single_episodes, repeats = (8, 1, 2) if quick else (BATCH_SIZE, 4, 3)
    study = 2 * episodes if quick else 8 * BATCH_SIZE  # through `episodes` fingers
    controllers = ("supervisor", "events")
    acrobot = gym.make("Acrobot-v1")
    acrobot_steps = 2_000 if quick else 20_000
    acrobot_run = _stepping(
        acrobot, _actions(acrobot.action_space, "random", acrobot_steps)
    )
    runs = {f"{name} batched": _batched(name, episodes) for name in controllers}
    # the machine's two cores: a process each, each running `episodes` at once
    runs[f"supervisor batched, 2 processes of {episodes} at once"] = _pooled(
        2 * episodes, episodes
    )
    # a study: many episodes through the same fingers (the last round's wait
    # for its longest episode shared by more of them)
    runs[f"supervisor batched, {study} episodes"] = _batched(
        "supervisor", study, episodes
    )
    runs[f"supervisor batched, {study} episodes, 2 processes"] = _pooled(
        study, episodes
    )
    runs["supervisor one at a time"] = _one_at_a_time(single_episodes)
    agent = SHIPPED_AGENT if SHIPPED_AGENT.is_file() else None
    if agent is not None and importlib.util.find_spec("stable_baselines3"):
        runs["ppo batched"] = _batched("ppo", episodes, model=str(agent))
        _batched("ppo", 2, model=str(agent))()  # warm up (load, build)
    for name in controllers:  # warm up (compile, build the controllers)
        _batched(name, 2)()
    rates = _rates(runs, acrobot_run, acrobot_steps, repeats)
    return {
        "config": {
            "quick": quick,
            "task": "full",
            "episodes_batched": episodes,
            "episodes_study": study,
            "episodes_one_at_a_time": single_episodes,
            "repeats": repeats,
            "acrobot_steps": acrobot_steps,
            "acrobot_workload": "random",
        },
        "acrobot_steps_per_second": _spread(rates["acrobot"]),
        "rows": [
            {
                "controller": name,
                "env_steps_per_second": _spread(rates[name]),
                "ratio_to_acrobot": _spread(
                    [r / a for r, a in zip(rates[name], rates["acrobot"], strict=True)]
                ),
            }
            for name in runs
        ],
    }


def _steps(records: list[dict[str, Any]]) -> int:
    """The env-steps of episodes' records (each its duration over the 1 ms step)."""
    return sum(round(r["duration"] / 1e-3) for r in records)


def _batched(
    name: str, count: int, fingers: int | None = None, model: str | None = None
) -> Callable[[], int]:
    """A run of ``count`` full-task episodes of controller ``name``, ``fingers`` at once."""
    from funnelgrasp.experiments.evaluate import make_controller, make_env_batch
    from funnelgrasp.runner import run_episodes

    def run() -> int:
        policy = make_controller(name, model)
        batch = make_env_batch("full", fingers or count)
        return _steps(run_episodes(policy, batch, list(range(count))))

    return run


def _pooled(count: int, batch: int) -> Callable[[], int]:
    """``count`` supervisor episodes as ``evaluate`` hands them to a pool of two processes."""
    from funnelgrasp.backends import LocalBackend, Work, chunks, run_in_order
    from funnelgrasp.experiments.evaluate import EvaluateConfig, evaluate_episodes

    def run() -> int:
        config = EvaluateConfig(controller="supervisor", task="full", episodes=count)
        backend = LocalBackend(2)
        pieces = chunks(list(range(count)), backend, batch=batch)
        work = [
            Work(evaluate_episodes, (config, seeds), len(seeds)) for seeds in pieces
        ]
        return _steps([r for piece in run_in_order(backend, work) for r in piece])

    return run


def _one_at_a_time(count: int) -> Callable[[], int]:
    """``count`` supervisor episodes one after another on the single env."""
    from funnelgrasp.experiments.evaluate import make_controller, make_env
    from funnelgrasp.runner import run_episode

    def run() -> int:
        env, policy = make_env("full"), make_controller("supervisor")
        return _steps([run_episode(env, policy, seed) for seed in range(count)])

    return run


def _rates(
    runs: dict[str, Callable[[], int]],
    acrobot_run: Callable[[], Any],
    acrobot_steps: int,
    repeats: int,
) -> dict[str, list[float]]:
    """Each run's env-steps per second per repeat, Acrobot-v1 timed in turn beside them."""
    rates: dict[str, list[float]] = {name: [] for name in ["acrobot", *runs]}
    for _ in range(repeats):
        rates["acrobot"].append(acrobot_steps / _timings(acrobot_run, 1)[0])
        for name, run in runs.items():
            start = time.perf_counter()
            steps = run()
            rates[name].append(steps / (time.perf_counter() - start))
    return rates


def format_supervision_report(report: dict[str, Any]) -> str:
    """A plain-text table of :func:`run_supervision_benchmark`'s report."""
    config = report["config"]
    acrobot = report["acrobot_steps_per_second"]
    lines = [
        f"median [min, max] over {config['repeats']} repeats; full task, "
        f"{config['episodes_batched']} episodes batched",
        f"Acrobot-v1 (random actions): {acrobot['median']:.3g} "
        f"[{acrobot['min']:.3g}, {acrobot['max']:.3g}] steps/s",
    ]
    for row in report["rows"]:
        rate, ratio = row["env_steps_per_second"], row["ratio_to_acrobot"]
        lines.append(
            f"{row['controller']:26} {rate['median']:>9.3g} env-steps/s  "
            f"x{ratio['median']:.2f} [{ratio['min']:.2f}, {ratio['max']:.2f}] Acrobot"
        )
    return "\n".join(lines)


BENCHMARKS = ("plant", "env", "closed-loop", "supervision", "all")


@dataclass(frozen=True)
class BenchConfig:
    """What ``funnelgrasp bench`` measures.

    Attributes:
        what: One benchmark, or all of them.
        quick: A short smoke run (the ratios are then rough).
    """

    what: str = option("all", help="which benchmark to run", choices=BENCHMARKS)
    quick: bool = option(False, help="a short smoke run")

    def __post_init__(self) -> None:
        """Validate."""
        if self.what not in BENCHMARKS:
            raise ValueError(f"what must be one of {BENCHMARKS}, got {self.what!r}")


def run_bench(config: BenchConfig, out: str | Path) -> dict[str, Any]:
    """Run the benchmarks asked for, print each table, write ``out/bench.json``."""
    out = prepare_output(out)  # before the runs: a bad folder fails now
    runs = {
        "plant": (run_plant_benchmark, format_report),
        "env": (run_env_benchmark, format_env_report),
        "closed-loop": (run_closed_loop_benchmark, format_closed_loop_report),
        "supervision": (run_supervision_benchmark, format_supervision_report),
    }
    report: dict[str, Any] = {}
    for name, (run, format_table) in runs.items():
        if config.what in (name, "all"):
            key = name.replace("-", "_")
            report[key] = run(quick=config.quick)
            print(format_table(report[key]))
    write_json(out / "bench.json", report)
    return report
