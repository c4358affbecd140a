"""Measure the grasp funnels' domains: run each controller alone from sampled starts inside its domain.

``funnelgrasp funnels --samples N --seed S --out DIR`` checks the supervisor's
composition (``verify()``) and, for each of the grasp's four funnels, draws
``N`` start states whose **true** features lie inside the funnel's domain
(:mod:`funnelgrasp.supervisors.estimate`), each with a fresh unknown object
from the environment's ranges, runs the funnel's controller alone with the
default sensors, and counts the starts from which the true state reaches the
funnel's goal before the horizon without failing. The controller's observer
starts at the true velocity plus an error inside the supervisor's speed
margin, as it would after a handover. ``DIR/funnels.json`` holds every start,
its outcome, and a one-sided 95 % Clopper–Pearson lower bound on the
probability that a start drawn so reaches the goal. Each controller is
entered as the supervisor enters it, by a bumpless handover
(``PIDController.take_over``) from one that held the start pose.

How each funnel's starts are drawn (the domain's box intersected with what a
start of that kind can be):

- ``preshape``, ``approach``: free poses (no contact) at a drawn rest tension and
  off-path offset, moving in a random direction at a drawn speed (task
  ``full``), before the object (rest tension below the one at which the closing
  finger first touches it: a free pose past the object is one a grasp reaches
  only by missing it);
- ``stabilize``: the environment's ``stabilize`` starts (pressing the object at a
  drawn force) with a drawn velocity; the goal's "task asks for manipulation"
  is the task's own success (the force held for its dwell);
- ``manipulate``: the ``manipulate`` starts with a drawn velocity; the goal is
  the task's success.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy import stats

from funnelgrasp.controllers import GraspApproachController
from funnelgrasp.controllers.base import PIDController
from funnelgrasp.experiments.evaluate import make_env
from funnelgrasp.options import option
from funnelgrasp.sim.closed_loop import Measurement
from funnelgrasp.supervisors import (
    FunnelLike,
    FunnelSupervisor,
    GraspEstimator,
    grasp_funnels,
)
from funnelgrasp.supervisors.estimate import FEATURES, complete
from funnelgrasp.tasks import (
    OBS_FORCE,
    OBS_FORCE_REFERENCE,
    OBS_MANIPULATING,
    OBS_Q,
    OBS_TARGET,
    ObjectRanges,
    TaskLimits,
    pose_pressing,
)

__all__ = [
    "DomainMeasurement",
    "FunnelsConfig",
    "estimate_errors",
    "format_funnels",
    "measure_domain",
    "run_funnels",
]

#: [s] how long each funnel gets to reach its goal
HORIZON = {"preshape": 1.5, "approach": 4.0, "stabilize": 3.0, "manipulate": 3.0}
#: the task whose starts each funnel's samples use
START_TASK = {
    "preshape": "full",
    "approach": "full",
    "stabilize": "stabilize",
    "manipulate": "manipulate",
}
#: [rad/s] how far the observer's velocity starts from the truth: the 99th
#: percentile of the estimate's speed error while each funnel runs
#: (``estimate_errors``, 10 episodes from seed 0)
OBSERVER_ERROR = {"preshape": 0.8, "approach": 0.4, "stabilize": 1.3, "manipulate": 1.9}
#: [N] the drawn pressing force of the contact funnels' starts (the tendon
#: presses about 1 N at most at 10 N of tension)
PRESS_FORCE = (0.04, 0.8)
#: the drawn ranges of the free starts' rest tension [N] and off-path offset [rad]
FREE_CLOSURE = {"preshape": (-0.5, 2.1), "approach": (0.6, 2.1)}
OFF_PATH = 0.1


@dataclass
class DomainMeasurement:
    """What the sampled starts of one funnel did."""

    funnel: str
    samples: int
    reached: int
    seed: int
    horizon: float
    lower_bound: float
    outcomes: dict[str, int]
    starts: list[dict[str, Any]]

    def as_dict(self) -> dict[str, Any]:
        """For the JSON records."""
        return asdict(self)


def _true_features(
    info: dict[str, Any], obs: np.ndarray, estimator: GraspEstimator, manipulating: bool
) -> np.ndarray:
    rest_tension, off_path = estimator.pose_features(np.asarray(info["q"]))
    return complete(
        [
            float(rest_tension),
            float(off_path),
            float(np.linalg.norm(info["qdot"])),
            float(info["contact_force"]),
            float(info["object_position"]),
            float(obs[OBS_FORCE_REFERENCE]),
            float(obs[OBS_TARGET]),
            1.0 if manipulating else 0.0,
        ]
    )


def _touch_rest_tension(env: Any, seed: int, estimator: GraspEstimator) -> float:
    """The rest tension at which the finger, closing along its rest path, first touches seed's object."""
    env.reset(seed=seed)
    obj = env.unwrapped.batch.plants[0].obj
    pose = pose_pressing(estimator.params, obj, 1e-6, TaskLimits().tension_max)
    return float(estimator.pose_features(pose)[0])


def _draw_start(
    name: str,
    rng: np.random.Generator,
    estimator: GraspEstimator,
    speed_max: float,
    touch: float,
) -> dict[str, Any]:
    """Reset options for one start of funnel ``name`` (a random velocity direction).

    Free starts are drawn before the object (rest tension below ``touch``, where the
    closing finger first meets it): a free pose past it is one a grasp reaches
    only by missing the object, and no closing controller recovers from it.
    """
    direction = rng.normal(size=2)
    qdot = direction / np.linalg.norm(direction) * rng.uniform(0.0, speed_max)
    options: dict[str, Any] = {"qdot": qdot}
    if name in FREE_CLOSURE:
        low, high = FREE_CLOSURE[name]
        rest_tension = rng.uniform(low, min(high, touch))
        path = estimator.tendon.rest_path / np.linalg.norm(estimator.tendon.rest_path)
        normal = np.array([-path[1], path[0]])
        offset = rng.uniform(0.0, OFF_PATH) * (1 if rng.random() < 0.5 else -1)
        q = estimator.model.static_equilibrium(rest_tension) + offset * normal
        options["q"] = q
    return options


@dataclass
class _DomainStart:
    """One drawn start inside a funnel's domain, as the environment was reset to it.

    Attributes:
        seed: The episode's reset seed.
        options: The reset's options (``qdot`` [rad/s], for free starts ``q`` [rad]).
        obs: The first observation.
        info: The reset's info (the true state).
        features: The true features of the start (:data:`FEATURES`).
    """

    seed: int
    options: dict[str, Any]
    obs: np.ndarray
    info: dict[str, Any]
    features: np.ndarray


def _measurement(obs: np.ndarray) -> Measurement:
    """What the controller reads of an observation: joint angles [rad] and force [N]."""
    return Measurement(obs[None, OBS_Q].astype(np.float64), np.array([obs[OBS_FORCE]]))


def _draw_domain_start(
    env: Any,
    name: str,
    funnel: FunnelLike,
    rng: np.random.Generator,
    estimator: GraspEstimator,
    speed_max: float,
    first_seed: int,
) -> _DomainStart:
    """Reset ``env`` to a start whose true features lie in ``funnel``'s domain.

    Args:
        env: The start task's environment.
        name: Which of the grasp's funnels (it says how starts are drawn).
        funnel: The funnel whose domain the start must lie in.
        rng: The starts' generator.
        estimator: The start's fresh estimator.
        speed_max: Fastest drawn joint speed [rad/s].
        first_seed: The first attempt's reset seed; attempt ``a`` uses ``+ a``.

    Raises:
        RuntimeError: If no start of 100 draws lies inside the domain.
    """
    asks = START_TASK[name] == "manipulate"  # the task asks for manipulation
    for attempt in range(100):  # redraw starts outside the domain (touching, ...)
        episode_seed = first_seed + attempt
        touch = (
            _touch_rest_tension(env, episode_seed, estimator)
            if name in FREE_CLOSURE
            else math.inf
        )
        options = _draw_start(name, rng, estimator, speed_max, touch)
        try:
            obs, info = env.reset(seed=episode_seed, options=options)
        except ValueError:
            continue
        features = _true_features(info, obs, estimator, asks)
        if funnel.domain.contains(features):
            return _DomainStart(episode_seed, options, obs, info, features)
    raise RuntimeError(f"no start inside {name}'s domain in 100 draws")


def _enter_funnel(
    funnel: FunnelLike,
    start: _DomainStart,
    estimator: GraspEstimator,
    rng: np.random.Generator,
    error_max: float,
) -> tuple[PIDController, np.ndarray]:
    """The funnel's controller, handed over to as the supervisor would, observer near the truth.

    Args:
        funnel: The funnel whose controller runs.
        start: The start it runs from.
        estimator: The start's estimator.
        rng: The starts' generator (it draws the observer's error).
        error_max: Largest drawn error of the observer's velocity [rad/s].

    Returns:
        The controller and the observer's initial velocity error ``(2,)`` [rad/s].
    """
    measurement = _measurement(start.obs)
    estimator.update(0.0, start.obs, None)
    controller = funnel.controller(start.obs, estimator)
    controller.reset(0.0, measurement)
    # entered as the supervisor enters a funnel, by a bumpless handover: from a
    # controller that held the start pose (the environment's starts are rest
    # poses on the tendon's path, held by their rest tension)
    holder = GraspApproachController(target=measurement.q[0], action_mode="tendon")
    holder.reset(0.0, measurement)
    holder.torque = holder.tendon.torque(
        np.clip(estimator.pose_features(measurement.q[0])[0], 0.0, holder.action_bound)
    )[None, :]
    controller.take_over(holder, measurement)
    # the observer starts where a handover would leave it: near the truth
    error = rng.normal(size=2)
    error *= rng.uniform(0.0, error_max) / np.linalg.norm(error)
    controller.estimator.reset(
        0.0, measurement.q, np.asarray(start.info["qdot"])[None] + error
    )
    return controller, error


def _run_to_goal(
    env: Any,
    name: str,
    funnel: FunnelLike,
    controller: PIDController,
    estimator: GraspEstimator,
    start: _DomainStart,
    dwell: float,
) -> tuple[str, dict[str, Any]]:
    """Run the controller alone until the true state holds the goal, fails or times out.

    Args:
        env: The environment, reset to ``start``.
        name: Which of the grasp's funnels (its horizon and start task).
        funnel: The funnel whose goal is checked.
        controller: Its controller, entered at the start.
        estimator: The start's estimator.
        start: Where the run starts.
        dwell: How long the goal must hold (the supervisor's handover) [s].

    Returns:
        The outcome (``"reached"``, ``"timeout"`` or the termination reason)
        and the last step's info.
    """
    asks = START_TASK[name] == "manipulate"  # the task asks for manipulation
    control_dt = float(env.unwrapped.batch.control_dt)
    obs, info = start.obs, start.info
    held = 0  # consecutive steps in the goal
    for step in range(round(HORIZON[name] / control_dt)):
        t = step * control_dt
        measurement = _measurement(obs)
        estimator.update(t, obs, controller.estimator)
        action = np.asarray(controller.update(t, measurement), np.float32)
        obs, _, terminated, truncated, info = env.step(action.reshape(1))
        success = info["termination_reason"] == "success"
        # the stabilize task's success is its asking for the manipulation
        inside = funnel.goal.contains(
            _true_features(info, obs, estimator, asks or success)
        )
        held = held + 1 if inside else 0
        # held for the supervisor's dwell (its handover), or at a success that
        # ends the task
        if held * control_dt >= dwell + control_dt - 1e-12 or (inside and success):
            return "reached", info
        if terminated or truncated:
            return info["termination_reason"] or "truncated", info
    return "timeout", info


def _start_record(
    start: _DomainStart, error: np.ndarray, outcome: str, info: dict[str, Any]
) -> dict[str, Any]:
    """One start's entry of :attr:`DomainMeasurement.starts` (``time``: its end [s])."""
    return {
        "seed": start.seed,
        "options": {k: np.asarray(v).tolist() for k, v in start.options.items()},
        "features": dict(zip(FEATURES, map(float, start.features), strict=True)),
        "estimate_error": float(np.linalg.norm(error)),
        "outcome": outcome,
        "time": float(info["time"]),
    }


def _success_lower_bound(reached: int, samples: int) -> float:
    """One-sided 95 % lower bound of a binomial proportion (Clopper–Pearson)."""
    if reached == 0:
        return 0.0
    return float(stats.beta.ppf(0.05, reached, samples - reached + 1))


def measure_domain(
    name: str, samples: int, seed: int, funnel: FunnelLike | None = None
) -> DomainMeasurement:
    """Run funnel ``name``'s controller from ``samples`` starts in its domain.

    Args:
        name: Which of the grasp's funnels (it says how starts are drawn).
        samples: Starts.
        seed: Seed of the starts and their objects.
        funnel: The funnel to measure in that role; the grasp's own if ``None``.
    """
    if name not in HORIZON:
        raise ValueError(f"name must be one of {tuple(HORIZON)}, got {name!r}")
    if samples < 1:
        raise ValueError(f"samples must be at least 1, got {samples!r}")
    supervisor = FunnelSupervisor()
    if funnel is None:
        funnel = next(f for f in supervisor.funnels if f.name == name)
    speed_max = min(float(funnel.domain.bounds.get("speed", (0.0, 10.0))[1]), 10.0)
    # contact funnels: press the objects across the domain's forces
    ranges = None if name in FREE_CLOSURE else ObjectRanges(initial_force=PRESS_FORCE)
    env = make_env(START_TASK[name], object_ranges=ranges)
    rng = np.random.default_rng([seed, sorted(HORIZON).index(name)])
    starts, reached = [], 0
    outcomes: dict[str, int] = {}
    for k in range(samples):
        estimator = GraspEstimator()
        start = _draw_domain_start(
            env, name, funnel, rng, estimator, speed_max, (seed * 1_000 + k) * 100
        )
        controller, error = _enter_funnel(
            funnel, start, estimator, rng, OBSERVER_ERROR[name]
        )
        outcome, info = _run_to_goal(
            env, name, funnel, controller, estimator, start, supervisor.dwell
        )
        reached += outcome == "reached"
        outcomes[outcome] = outcomes.get(outcome, 0) + 1
        starts.append(_start_record(start, error, outcome, info))
    env.close()
    return DomainMeasurement(
        name,
        samples,
        reached,
        seed,
        HORIZON[name],
        _success_lower_bound(reached, samples),
        outcomes,
        starts,
    )


def estimate_errors(episodes: int, seed: int) -> dict[str, dict[str, dict[str, float]]]:
    """How far the supervisor's estimate is from the truth, per running funnel and feature.

    The estimate formed at a sample is compared with the true state at that
    sample, over full default-noise episodes of the supervisor. The margins
    (:data:`~funnelgrasp.supervisors.supervisor.DEFAULT_MARGIN`) should cover
    these errors for membership of the estimate to say something of the
    truth. ``travel`` is compared with the object's true position.

    Returns:
        ``{funnel: {feature: {"std", "p99", "max", "samples"}}}`` of
        ``|estimate − truth|``.
    """
    from funnelgrasp.experiments.evaluate import run_episode

    env = make_env("full")
    supervisor = FunnelSupervisor()
    errors: dict[str, list[np.ndarray]] = {}
    truth: list[np.ndarray] = []  # the true features at the sample the policy saw

    def on_step(obs: np.ndarray, info: dict[str, Any]) -> None:
        if truth:
            errors.setdefault(supervisor.active, []).append(
                np.abs(supervisor.estimate - truth[0])
            )
        truth[:] = [
            _true_features(info, obs, supervisor.estimator, bool(obs[OBS_MANIPULATING]))
        ]

    for k in range(episodes):
        obs, info = env.reset(seed=seed + k)
        truth[:] = [
            _true_features(info, obs, supervisor.estimator, bool(obs[OBS_MANIPULATING]))
        ]
        run_episode(env, supervisor, seed + k, on_step)
        truth.clear()
    env.close()
    report = {}
    for funnel, rows in errors.items():
        table = np.array(rows)
        report[funnel] = {
            name: {
                "std": float(table[:, j].std()),
                "p99": float(np.percentile(table[:, j], 99)),
                "max": float(table[:, j].max()),
                "samples": int(table.shape[0]),
            }
            for j, name in enumerate(FEATURES)
        }
    return report


@dataclass(frozen=True)
class FunnelsConfig:
    """What ``funnelgrasp funnels`` runs (all of it goes into ``funnels.json``).

    Attributes:
        samples: Starts per funnel.
        seed: Seed of the starts, the objects and the noise.
    """

    samples: int = option(100, help="starts per funnel")
    seed: int = option(0, help="seed of the starts, the objects and the noise")

    def __post_init__(self) -> None:
        """Validate."""
        if self.samples < 1:
            raise ValueError(f"samples must be at least 1, got {self.samples!r}")


def run_funnels(config: FunnelsConfig, out: str | Path) -> dict[str, Any]:
    """``verify()`` and every funnel's domain measurement; writes ``out/funnels.json``."""
    samples, seed = config.samples, config.seed
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    supervisor = FunnelSupervisor()
    report = {
        "verify": supervisor.verify(seed=seed).as_dict(),
        "domains": {
            f.name: measure_domain(f.name, samples, seed).as_dict()
            for f in grasp_funnels()
        },
        "estimate_errors": estimate_errors(episodes=10, seed=seed),
        "margin": supervisor.margin,
        "funnels": supervisor.evidence(),
        "config": {
            "samples": samples,
            "seed": seed,
            "horizon": HORIZON,
            "sensors": "plant.sensors.default_sensors(1.0)",
        },
        "seconds": time.perf_counter() - started,
    }
    (out / "funnels.json").write_text(json.dumps(report, indent=2, allow_nan=False))
    return report


def format_funnels(report: dict[str, Any]) -> str:
    """The verify report's verdict and a line per measured domain."""
    lines = [
        "prepares relations: " + ("all hold" if report["verify"]["ok"] else "SOME FAIL")
    ]
    for relation in report["verify"]["relations"]:
        verdict = "holds" if relation["holds"] else "FAILS"
        what = (
            f"{relation['source']} prepares {relation['destination']}"
            if relation["kind"] == "prepares"
            else f"{relation['source']} keeps its goal"
        )
        lines.append(f"  {what}: {verdict}")
    funnels = list(report["estimate_errors"])
    lines.append("estimate |error| p99 while each funnel runs, beside the margin:")
    lines.append(
        f"  {'feature':<14} {'margin':>8} " + " ".join(f"{f:>10}" for f in funnels)
    )
    for name, margin in report["margin"].items():
        p99 = " ".join(
            f"{report['estimate_errors'][f][name]['p99']:>10.3g}" for f in funnels
        )
        lines.append(f"  {name:<14} {margin:>8.3g} {p99}")
    lines.append(f"{'funnel':<12} {'reached':>9} {'95% lower':>10}  outcomes")
    for name, d in report["domains"].items():
        lines.append(
            f"{name:<12} {d['reached']:>4}/{d['samples']:<4} {d['lower_bound']:>10.3f}  "
            f"{d['outcomes']}"
        )
    return "\n".join(lines)
