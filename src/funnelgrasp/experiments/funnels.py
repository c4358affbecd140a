"""Measure the grasp funnels' evidence: margins from the estimate's errors, domains from sampled starts.

``funnelgrasp funnels --noise-scale S --samples N --seed K [--store]`` measures,
for the sensors ``default_sensors(S)``:

1. **the runtime margins**: full-task episodes of the supervisor, the estimate
   compared with the true state at every sample (from 20 ms after each switch:
   the filters' settling, which the handover's dwell and entry band cover),
   per running funnel and feature; the margins are the 99th percentiles;
2. **each funnel's domain**: ``N`` start states whose *true* features lie in
   the funnel's proposed domain (:mod:`funnelgrasp.funnels.grasp`), each with a
   fresh unknown object, the controller entered by a bumpless handover
   (``PIDController.take_over``) from one that held the start pose, its
   observer off the true velocity by up to the measured speed margin; a start
   counts as reached when the true state holds the funnel's goal for the
   supervisor's dwell before the horizon, without failing. The record keeps
   every start, its outcome, and a one-sided 95 % Clopper–Pearson lower bound
   on the probability that a start drawn so reaches the goal (the grasp's
   funnels run many starts at once over the batched env, each to the record
   it gets alone);
3. **the composition**: ``verify()`` with the measured margins.

``DIR/funnels.json`` holds all of it; ``--store`` also writes it into the
package (``funnelgrasp/funnels/data/grasp-noise-S.json``), where the supervisor
built for those sensors loads it (:mod:`funnelgrasp.funnels.evidence`).

How each funnel's starts are drawn (the domain's box intersected with what a
start of that kind can be):

- ``preshape``, ``approach``: free poses (no contact) at a drawn rest tension and
  off-path offset, moving in a random direction at a drawn speed (task
  ``full``), before the object (rest tension below the one at which the closing
  finger first touches it: a free pose past the object is one a grasp reaches
  only by missing it);
- ``hold``, ``stabilize``: the environment's ``stabilize`` starts (pressing a
  fixed object at a drawn force) with a drawn velocity; the goal's "task asks
  for manipulation" is the task's own success (the force held for its dwell);
- ``manipulate``: the ``manipulate`` starts with a drawn velocity; the goal is
  the task's success.
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib.metadata
import json
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy import stats

from funnelgrasp.backends import Backend, LocalBackend, Work, run_in_order
from funnelgrasp.checks import check_seed
from funnelgrasp.controllers import kernel
from funnelgrasp.controllers.bank import ControllerBank
from funnelgrasp.controllers.grasp import GraspControllers
from funnelgrasp.experiments.evaluate import make_env, make_env_batch
from funnelgrasp.funnels import (
    GRASP_FUNNELS,
    PROPOSAL,
    Funnel,
    FunnelLike,
    GraspEstimator,
    proposed_funnels,
)
from funnelgrasp.funnels.estimate import FEATURE_UNITS, FEATURES, complete
from funnelgrasp.funnels.estimate_kernel import state_features
from funnelgrasp.funnels.evidence import (
    EVIDENCE_FORMAT,
    Setting,
    fingerprint,
    sensor_record,
    store_evidence,
)
from funnelgrasp.funnels.funnel import controller_record
from funnelgrasp.options import option
from funnelgrasp.plant.sensors import default_sensors
from funnelgrasp.progress import bar
from funnelgrasp.results import (
    check_writable,
    prepare_output,
    provenance,
    write_json,
    write_text,
)
from funnelgrasp.rl.funnel import (
    LEARNED_NAME,
    LEARNED_ROLE,
    file_hash,
    learned_chain,
    learned_evidence_path,
)
from funnelgrasp.runner import run_episodes
from funnelgrasp.supervisors import FunnelSupervisor
from funnelgrasp.supervisors.supervisor import PROPOSED_MARGIN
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
    "DOMAIN_FINGERS",
    "ERROR_QUANTILES",
    "HORIZON",
    "MARGIN_QUANTILE",
    "MEASUREMENT_SEEDS",
    "PRESS_FORCE",
    "SETTLE",
    "DomainMeasurement",
    "FunnelsConfig",
    "estimate_errors",
    "format_funnels",
    "margins_from_errors",
    "measure_domain",
    "measure_evidence",
    "measure_learned",
    "run_funnels",
]

#: [s] how long each funnel gets to reach its goal
HORIZON = {
    "preshape": 1.5,
    "approach": 4.0,
    "hold": 3.0,
    "stabilize": 3.0,
    "manipulate": 3.0,
}
#: the task whose starts each funnel's samples use
START_TASK = {
    "preshape": "full",
    "approach": "full",
    "hold": "stabilize",
    "stabilize": "stabilize",
    "manipulate": "manipulate",
}
#: the measurements' episodes and starts reset with seeds from here on, apart
#: from the evaluations' (episode k of an evaluation from seed S uses S + k)
MEASUREMENT_SEEDS = 1_000_000
#: the quantile of the estimate's error the runtime margins are [%]
MARGIN_QUANTILE = 99.0
#: the features whose estimate has an error (the references and the phase
#: flags are observed exactly), and the feature whose error each derived one has
ESTIMATED = {
    "rest_tension": "rest_tension",
    "off_path": "off_path",
    "speed": "speed",
    "force": "force",
    "travel": "travel",
    "force_error": "force",
    "travel_error": "travel",
}
#: [s] the estimate's errors are counted from this long after a funnel starts
#: (two time constants of the estimate's filters: what a handover's dwell and
#: entry band cover)
SETTLE = 0.02
#: [%] the quantiles of the estimate's error recorded per funnel and feature
ERROR_QUANTILES = (50, 90, 95, 99, 99.9)
#: [N] the drawn pressing force of the contact funnels' starts (the tendon
#: presses about 1 N at most at 10 N of tension)
PRESS_FORCE = (0.04, 0.8)
#: the drawn ranges of the free starts' rest tension [N] and off-path offset [rad]
FREE_CLOSURE = {"preshape": (-0.5, 2.1), "approach": (0.6, 2.1)}
OFF_PATH = 0.1
#: fingers a batched domain measurement runs at once (each holds a few kB)
DOMAIN_FINGERS = 256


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
    info: dict[str, Any],
    obs: np.ndarray,
    estimator: GraspEstimator,
    manipulating: bool,
    confirmed: bool | None = None,
) -> np.ndarray:
    """The features of the true state (the flags as observed, or as given)."""
    rest_tension, off_path = estimator.pose_features(np.asarray(info["q"]))
    if confirmed is None:
        confirmed = info.get("phase") in ("stabilize", "manipulate")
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
            1.0 if confirmed else 0.0,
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


def _observer_error(rng: np.random.Generator, error_max: float) -> np.ndarray:
    """The observer's initial velocity error ``(2,)`` [rad/s]: a random direction, up to ``error_max``."""
    error = rng.normal(size=2)
    error *= rng.uniform(0.0, error_max) / np.linalg.norm(error)
    return error


def _start_record(
    start: _DomainStart, error: np.ndarray, outcome: str, end: float
) -> dict[str, Any]:
    """One start's entry of :attr:`DomainMeasurement.starts` (``time``: its ``end`` [s])."""
    return {
        "seed": start.seed,
        "options": {k: np.asarray(v).tolist() for k, v in start.options.items()},
        "features": dict(zip(FEATURES, map(float, start.features), strict=True)),
        "estimate_error": float(np.linalg.norm(error)),
        "outcome": outcome,
        "time": end,
    }


def _success_lower_bound(reached: int, samples: int) -> float:
    """One-sided 95 % lower bound of a binomial proportion (Clopper–Pearson)."""
    if reached == 0:
        return 0.0
    return float(stats.beta.ppf(0.05, reached, samples - reached + 1))


def measure_domain(
    name: str,
    samples: int,
    seed: int,
    funnel: FunnelLike | None = None,
    noise_scale: float = 1.0,
    observer_error: float = 0.3,
    dwell: float = 0.005,
    progress: Callable[[int], None] | None = None,
    fingers: int = DOMAIN_FINGERS,
    objects: ObjectRanges | None = None,
) -> DomainMeasurement:
    """Run funnel ``name``'s controller from ``samples`` starts in its domain.

    The starts and the observer's errors are drawn first, one after another
    on the single env; then the runner (:func:`~funnelgrasp.runner.run_episodes`)
    runs them ``fingers`` at a time: each finger reset with its start's seed
    and options, the funnel's controller entered by a bumpless handover from
    a controller that held the start pose (its tension, no velocity estimate,
    the raw force), the observer's velocity then set to the truth plus the
    drawn error; the goal is checked on the true state. Any funnel's
    controller runs so (a user's included); a start's record does not depend
    on the starts run beside it.

    Args:
        name: Which of the grasp's funnels (it says how starts are drawn).
        samples: Starts.
        seed: Seed of the starts and their objects.
        funnel: The funnel to measure in that role; the grasp's proposed one if
            ``None``.
        noise_scale: The sensors: ``default_sensors(noise_scale)``.
        observer_error: Largest error of the observer's velocity at the
            start [rad/s] (the measured margin on the speed: where a handover
            may leave it).
        dwell: How long the goal must hold (the supervisor's) [s].
        progress: Called with ``1`` after each start.
        fingers: Starts run at once.
        objects: The objects the starts meet; the env's defaults if ``None``.
    """
    if name not in HORIZON:
        raise ValueError(f"name must be one of {tuple(HORIZON)}, got {name!r}")
    if samples < 1:
        raise ValueError(f"samples must be at least 1, got {samples!r}")
    if not (isinstance(fingers, int) and fingers >= 1):
        raise ValueError(f"fingers must be a whole number >= 1, got {fingers!r}")
    if funnel is None:
        funnel = next(f for f in proposed_funnels() if f.name == name)
    speed_max = _speed_max(funnel)
    ranges = _start_ranges(name, objects)
    env = make_env(START_TASK[name], noise_scale, object_ranges=ranges)
    rng = _starts_rng(name, seed)
    drawn = []
    for k in range(samples):
        start = _draw_domain_start(
            env, name, funnel, rng, GraspEstimator(), speed_max, _first_seed(seed, k)
        )
        drawn.append((start, _observer_error(rng, observer_error)))
    env.close()
    batch = make_env_batch(START_TASK[name], min(fingers, samples), noise_scale, ranges)
    entry = _FunnelEntry(funnel, drawn, float(batch.control_dt))
    judge = _GoalJudge(name, funnel, drawn, dwell, float(batch.control_dt), progress)
    ends = run_episodes(
        entry,
        batch,
        [(start.seed, start.options) for start, _ in drawn],
        judge=judge,
        quiet=True,
    )
    starts = [
        _start_record(start, error, end["outcome"], end["time"])
        for (start, error), end in zip(drawn, ends, strict=True)
    ]
    return _domain_measurement(name, samples, seed, starts)


class _FunnelEntry:
    """The domain measurement's "policy": a funnel's controller entered at each drawn start."""

    def __init__(
        self,
        funnel: FunnelLike,
        drawn: list[tuple[_DomainStart, np.ndarray]],
        control_dt: float,
    ) -> None:
        self.funnel, self.drawn, self.control_dt = funnel, drawn, control_dt

    def runtime(self, n: int) -> _EntryRows:
        return _EntryRows(self, n)

    def compiled_path(self) -> tuple[list[str], dict[str, bool]]:
        law = self.funnel.controller(self.drawn[0][0].obs, GraspEstimator()).law
        slow = [] if law.compiled or law.external else [f"law {law.name!r}"]
        return slow, {law.name: law.compiled}


class _EntryRows:
    """The rows of :class:`_FunnelEntry`: a controller bank, each row entered at its start."""

    def __init__(self, entry: _FunnelEntry, n: int) -> None:
        self.entry = entry
        self.estimator = GraspEstimator()  # for the held pose's tension
        self.bank = ControllerBank(self.estimator.params, n)
        self.steps = np.zeros(n, dtype=np.int64)

    def start(self, rows: np.ndarray, episodes: np.ndarray) -> None:
        """Enter the funnel at the drawn starts ``episodes`` in ``rows``."""
        drawn = [self.entry.drawn[k] for k in episodes.tolist()]
        obs = np.array([start.obs for start, _ in drawn], dtype=np.float64)
        q, force = obs[:, OBS_Q], obs[:, OBS_FORCE]
        # what a controller that held the start pose hands over: its tension
        # (the rest tension of the pose, in the tendon's bounds), no velocity
        # estimate, the raw force
        held = np.clip(
            self.estimator.pose_features(q)[0], 0.0, TaskLimits().tension_max
        )
        model = self.bank.rows.model
        previous = np.zeros((rows.size, 7))
        previous[:, 0] = kernel.MODE_TENDON
        previous[:, 3] = force
        previous[:, 5] = held * model[kernel.M_TENDON_P]
        previous[:, 6] = held * model[kernel.M_TENDON_D]
        built = [
            self.entry.funnel.controller(start.obs, GraspEstimator())
            for start, _ in drawn
        ]
        self.bank.begin(rows, np.zeros(rows.size), q, force, built, previous)
        # the observer starts where a handover would leave it: near the truth
        self.bank.rows.estimate[rows, 2:4] = [
            np.asarray(start.info["qdot"]) + error for start, error in drawn
        ]
        self.steps[rows] = 0

    def act(self, rows: np.ndarray, obs: np.ndarray) -> np.ndarray:
        t = self.steps[rows] * self.entry.control_dt
        self.steps[rows] += 1
        action = self.bank.act(rows, t, obs, obs[:, OBS_Q], obs[:, OBS_FORCE])
        return action[:, 0]

    def describe(self, i: int) -> dict[str, Any]:
        laws = self.bank.laws(i)
        return {"path": "compiled" if all(laws.values()) else "python",
                "rule": "", "laws": laws}  # fmt: skip


class _GoalJudge:
    """When a start's run ends: its goal held for the dwell on the true state, a failure, or the horizon."""

    def __init__(
        self,
        name: str,
        funnel: FunnelLike,
        drawn: list[tuple[_DomainStart, np.ndarray]],
        dwell: float,
        control_dt: float,
        progress: Callable[[int], None] | None,
    ) -> None:
        self.funnel, self.progress, self.control_dt = funnel, progress, control_dt
        self.asks = START_TASK[name] == "manipulate"  # the task asks for manipulation
        self.horizon = round(HORIZON[name] / control_dt)
        self.enough = dwell + control_dt - 1e-12  # held for the supervisor's dwell
        self.model = kernel.pack_model(GraspEstimator().params)
        self.held = np.zeros(len(drawn), dtype=np.int64)  # steps in the goal, per start

    def __call__(
        self,
        rows: np.ndarray,
        episodes: np.ndarray,
        obs: np.ndarray,
        info: dict[str, np.ndarray],
        steps: np.ndarray,
        over: np.ndarray,
    ) -> dict[int, dict[str, Any]]:
        reason = info["termination_reason"][rows]
        success = reason == "success"
        # the stabilize task's success is its asking for the manipulation
        features = _goal_features(info, obs, rows, self.model, self.asks | success)
        inside = self.funnel.goal.contains(features)
        self.held[episodes] = np.where(inside, self.held[episodes] + 1, 0)
        reached = (self.held[episodes] * self.control_dt >= self.enough) | (
            inside & success
        )
        ended = reached | over | (steps >= self.horizon)
        out = {}
        for j in np.flatnonzero(ended).tolist():
            outcome = (
                "reached"
                if reached[j]
                else (str(reason[j]) or "truncated")
                if over[j]
                else "timeout"
            )
            out[int(rows[j])] = {
                "outcome": outcome,
                "time": float(info["time"][rows[j]]),
            }
            if self.progress is not None:
                self.progress(1)
        return out


def _goal_features(
    info: dict[str, np.ndarray],
    obs: np.ndarray,
    rows: np.ndarray,
    model: np.ndarray,
    manipulating: np.ndarray,
) -> np.ndarray:
    """:func:`_true_features` of fingers ``rows`` ``(len(rows), 11)`` (the touch as observed).

    The pose features and the speed through the estimate's own compiled
    statement of them (:func:`~funnelgrasp.funnels.estimate_kernel.state_features`).
    """
    state = np.empty((rows.size, 3))
    state_features(
        np.ascontiguousarray(info["q"][rows]),
        np.ascontiguousarray(info["qdot"][rows]),
        model,
        state,
    )
    if "phase" in info:
        confirmed = np.isin(info["phase"][rows], ("stabilize", "manipulate"))
    else:
        confirmed = np.zeros(rows.size, dtype=bool)
    return complete(
        np.stack(
            [
                state[:, 0],
                state[:, 1],
                state[:, 2],
                info["contact_force"][rows],
                info["object_position"][rows],
                obs[:, OBS_FORCE_REFERENCE],
                obs[:, OBS_TARGET],
                manipulating.astype(np.float64),
                confirmed.astype(np.float64),
            ],
            axis=-1,
        )
    )


def _start_ranges(name: str, objects: ObjectRanges | None = None) -> ObjectRanges:
    """Where funnel ``name``'s objects are drawn: the contact funnels press them across the domain's forces."""
    objects = objects or ObjectRanges()
    if name in FREE_CLOSURE:
        return objects
    return dataclasses.replace(objects, initial_force=PRESS_FORCE)


def _speed_max(funnel: FunnelLike) -> float:
    """Fastest drawn start speed [rad/s]: the domain's, at most 10 rad/s."""
    return min(float(funnel.domain.bounds.get("speed", (0.0, 10.0))[1]), 10.0)


def _starts_rng(name: str, seed: int) -> np.random.Generator:
    """The generator of funnel ``name``'s starts (seeded by its name too)."""
    return np.random.default_rng([seed, sorted(HORIZON).index(name)])


def _first_seed(seed: int, k: int) -> int:
    """The reset seed of start ``k``'s first draw (its redraws follow it)."""
    return MEASUREMENT_SEEDS + (seed * 1_000 + k) * 100


def _domain_measurement(
    name: str, samples: int, seed: int, starts: list[dict[str, Any]]
) -> DomainMeasurement:
    """The measurement of the starts' records, in their order."""
    outcomes: dict[str, int] = {}
    for record in starts:
        outcomes[record["outcome"]] = outcomes.get(record["outcome"], 0) + 1
    reached = outcomes.get("reached", 0)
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


def estimate_errors(
    episodes: int,
    seed: int,
    noise_scale: float = 1.0,
    settle: float = SETTLE,
    supervisor: FunnelSupervisor | None = None,
    progress: Callable[[int], None] | None = None,
    objects: ObjectRanges | None = None,
) -> dict[str, dict[str, dict[str, float]]]:
    """How far the supervisor's estimate is from the truth, per running funnel and feature.

    The estimate formed at a sample is compared with the true state at that
    sample, over full-task episodes of the supervisor with the sensors
    ``default_sensors(noise_scale)``, from ``settle`` seconds after each
    switch on. The runtime margins are quantiles of these errors.
    ``travel`` is compared with the object's true position.

    Args:
        episodes: Episodes (seeds ``seed`` on).
        seed: The first episode's seed.
        noise_scale: The sensors.
        settle: How long after a switch the errors are not counted [s].
        supervisor: The supervisor that runs; over the proposed funnels with
            :data:`~funnelgrasp.supervisors.supervisor.PROPOSED_MARGIN` if ``None``.
        progress: Called with ``1`` after each episode.
        objects: The objects; the env's defaults if ``None``.

    Returns:
        ``{funnel: {feature: {"std", "p50", ..., "max", "samples"}}}`` of
        ``|estimate − truth|``.
    """
    from funnelgrasp.experiments.evaluate import run_episode

    env = make_env("full", noise_scale, object_ranges=objects)
    if supervisor is None:
        supervisor = FunnelSupervisor(proposed_funnels(), margin=PROPOSED_MARGIN)
    errors: dict[str, list[np.ndarray]] = {}
    truth: list[np.ndarray] = []  # the true features at the sample the policy saw

    def on_step(obs: np.ndarray, info: dict[str, Any]) -> None:
        since = supervisor.time - supervisor.switches[-1].time
        if truth and since >= settle - 1e-12:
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
        if progress is not None:
            progress(1)
    env.close()
    report = {}
    for funnel, rows in errors.items():
        table = np.array(rows)
        report[funnel] = {
            name: {
                "std": float(table[:, j].std()),
                **{
                    f"p{q:g}": float(np.percentile(table[:, j], q))
                    for q in ERROR_QUANTILES
                },
                "max": float(table[:, j].max()),
                "samples": int(table.shape[0]),
            }
            for j, name in enumerate(FEATURES)
        }
    return report


def margins_from_errors(
    errors: dict[str, dict[str, dict[str, float]]], quantile: float = MARGIN_QUANTILE
) -> dict[str, dict[str, float]]:
    """Each funnel's runtime margins: the ``quantile`` of the estimate's error while it runs.

    The derived features take their base feature's (``force_error``:
    ``force``'s); the references and the flags are observed exactly and get
    none. A funnel that never ran gets the largest of the others'.
    """
    key = f"p{quantile:g}"
    margins = {
        funnel: {name: float(table[base][key]) for name, base in ESTIMATED.items()}
        for funnel, table in errors.items()
        if funnel
    }
    widest = {name: max(m[name] for m in margins.values()) for name in ESTIMATED}
    for funnel in GRASP_FUNNELS:
        margins.setdefault(funnel, dict(widest))
    return margins


def _with_margins(
    funnels: list[Funnel], margins: dict[str, dict[str, float]]
) -> list[Funnel]:
    """The funnels with ``margins`` in their evidence (what the supervisor reads)."""
    for funnel in funnels:
        funnel.evidence = {**PROPOSAL, "margin": margins[funnel.name]}
    return funnels


@dataclass(frozen=True)
class FunnelsConfig:
    """What ``funnelgrasp funnels`` runs (all of it goes into ``funnels.json``).

    Attributes:
        samples: Starts per funnel.
        seed: Seed of the starts, the objects and the noise.
        noise_scale: The sensors measured for: ``default_sensors(noise_scale)``.
        episodes: Full-task episodes the margins are measured on.
        store: A folder to store the evidence in, where a supervisor finds it
            (``FunnelSupervisor(evidence=DIR)`` or ``$FUNNELGRASP_EVIDENCE``);
            with ``learned``, any value stores it beside the model.
        object_ranges: A JSON file of ``ObjectRanges`` fields: the objects
            (and references) to measure for; the env's defaults if ``None``.
    """

    samples: int = option(100, help="starts per funnel")
    seed: int = option(0, help="seed of the starts, the objects and the noise")
    noise_scale: float = option(
        1.0,
        help="the sensors measured for: the default sensors' noise times this "
        "(10: ten times the noise)",
    )
    episodes: int = option(
        20, help="full-task episodes the runtime margins are measured on"
    )
    store: str | None = option(
        None,
        help="a folder to store the evidence in (grasp-noise-S[-objects-H].json), "
        "where a supervisor finds it: FunnelSupervisor(evidence=DIR) or "
        "$FUNNELGRASP_EVIDENCE; the package's own is src/funnelgrasp/funnels/data "
        "in a checkout; with --learned, any DIR stores it beside the model",
    )
    object_ranges: str | None = option(
        None,
        help='a JSON file of ObjectRanges fields (e.g. {"force_reference": [0.6, '
        "1.2]}): the objects and references to measure for; the env's defaults if "
        "omitted",
    )
    learned: str | None = option(
        None,
        help="measure an SB3 agent (a funnelgrasp train output, e.g. "
        "policies/ppo-full/best_model.zip) as the chain's approach funnel "
        "instead of the grasp's funnels",
    )

    def __post_init__(self) -> None:
        """Validate."""
        check_seed("seed", self.seed)
        if self.samples < 1:
            raise ValueError(f"samples must be at least 1, got {self.samples!r}")
        if self.episodes < 1:
            raise ValueError(f"episodes must be at least 1, got {self.episodes!r}")
        if not (self.noise_scale >= 0 and math.isfinite(self.noise_scale)):
            raise ValueError(
                "noise_scale must be non-negative and finite (1: the default "
                f"sensors), got {self.noise_scale!r}"
            )
        self.objects()  # a file that is not one is refused now

    def objects(self) -> ObjectRanges:
        """The object ranges measured for.

        Raises:
            FileNotFoundError: If ``object_ranges`` names no file.
            ValueError: If it holds no valid ``ObjectRanges``.
        """
        if self.object_ranges is None:
            return ObjectRanges()
        path = Path(self.object_ranges)
        if not path.is_file():
            raise FileNotFoundError(
                f"object_ranges must be a JSON file of ObjectRanges fields, "
                f"{path} does not exist"
            )
        try:
            data = json.loads(path.read_text())
        except json.JSONDecodeError as error:
            raise ValueError(f"object_ranges {path} is not JSON: {error}") from None
        return ObjectRanges.from_dict(data)

    def setting(self) -> Setting:
        """The setting measured in: these sensors and objects, the rest the env's defaults."""
        return Setting(default_sensors(self.noise_scale), self.objects())

    def label(self) -> str:
        """The stored file's label: the sensors, and the objects' hash if not the defaults."""
        label = f"noise-{self.noise_scale:g}"
        objects = self.objects()
        if objects != ObjectRanges():
            text = json.dumps(objects.to_dict(), sort_keys=True)
            label += "-objects-" + hashlib.sha256(text.encode()).hexdigest()[:8]
        return label


def _domain_record(
    name: str,
    samples: int,
    seed: int,
    funnel: FunnelLike,
    noise_scale: float,
    observer_error: float,
    dwell: float,
    progress: Callable[[int], None] | None,
    objects: ObjectRanges | None = None,
) -> dict[str, Any]:
    """:func:`measure_domain`'s record: one funnel's domain as a piece of work."""
    return measure_domain(
        name,
        samples,
        seed,
        funnel,
        noise_scale,
        observer_error=observer_error,
        dwell=dwell,
        progress=progress,
        objects=objects,
    ).as_dict()


def measure_evidence(
    config: FunnelsConfig, backend: Backend | None = None
) -> dict[str, Any]:
    """Measure the grasp funnels' margins, domains and composition for one sensor setting.

    1. Margins: the estimate's errors while each funnel runs
       (:func:`estimate_errors`, the supervisor on the proposed boxes and
       :data:`~funnelgrasp.supervisors.supervisor.PROPOSED_MARGIN`); their
       quantiles are the margins. (A second pass on the measured margins
       would measure the errors of a supervisor that behaves differently, not
       the sensors' any better: the errors are the sensors' and the
       controllers' observers'.)
    2. Each funnel's domain (:func:`measure_domain`): starts inside the
       proposed domain, the observer off by up to the measured speed margin.
    3. ``verify()`` of the chain with the measured margins.

    Args:
        config: What to measure.
        backend: Where the funnels' domains are measured, one piece of work
            each (this process if ``None``); the same record on every backend.

    Returns:
        The evidence record (:mod:`funnelgrasp.funnels.evidence` describes it).
    """
    if backend is None:
        backend = LocalBackend()
    started = time.perf_counter()
    setting = config.setting()
    objects = setting.object_ranges
    runs = config.episodes + config.samples * len(proposed_funnels())
    with bar(runs, "funnels (episodes, then starts)", "run") as shown:
        errors = estimate_errors(
            config.episodes,
            MEASUREMENT_SEEDS + config.seed,
            config.noise_scale,
            progress=shown.update,
            objects=objects,
        )
        margins = margins_from_errors(errors)
        funnels = _with_margins(proposed_funnels(), margins)
        supervisor = FunnelSupervisor(funnels, object_ranges=objects)
        domains = _measured_domains(
            config, funnels, margins, supervisor, backend, shown
        )
    record = {
        "format": EVIDENCE_FORMAT,
        "sensors": sensor_record(setting.sensors),
        "noise_scale": config.noise_scale,
        "objects": objects.to_dict(),
        "limits": TaskLimits().to_dict(),
        "controllers": asdict(GraspControllers()),
        "setting": setting.record(),
        "fingerprint": fingerprint(proposed_funnels(), setting),
        "fingerprint_boxes": fingerprint(
            proposed_funnels(), setting, controllers=False
        ),
        "command": _command(config),
        "config": asdict(config),
        "code_version": importlib.metadata.version("funnelgrasp"),
        "margin_quantile": MARGIN_QUANTILE,
        "settle": SETTLE,
        "estimate_errors": errors,
        "estimate_errors_margin": PROPOSED_MARGIN,
        "verify": supervisor.verify(seed=config.seed).as_dict(),
        "funnels": {
            f.name: {
                "status": "measured",
                "domain": f.domain.as_dict(),
                "goal": f.goal.as_dict(),
                "margin": margins[f.name],
                "controller": controller_record(f),
                **domains[f.name],
            }
            for f in funnels
        },
        "seconds": time.perf_counter() - started,
    }
    return record


def _measured_domains(
    config: FunnelsConfig,
    funnels: list[Funnel],
    margins: dict[str, dict[str, float]],
    supervisor: FunnelSupervisor,
    backend: Backend,
    shown: Any,
) -> dict[str, dict[str, Any]]:
    """Each funnel's domain measurement, a piece of work each (its starts seeded by its name)."""
    here = backend.in_process
    work = [
        Work(
            _domain_record,
            (
                f.name,
                config.samples,
                config.seed,
                f,
                config.noise_scale,
                margins[f.name]["speed"],
                supervisor.dwell,
                shown.update if here else None,
                config.objects(),
            ),
            config.samples,
        )
        for f in funnels
    ]
    records = run_in_order(
        backend, work, None if here else lambda i, _: shown.update(work[i].size)
    )
    return {f.name: record for f, record in zip(funnels, records, strict=True)}


def _command(config: FunnelsConfig) -> str:
    """The command that measured ``config`` (and stores it again)."""
    parts = [
        "funnelgrasp funnels",
        f"--noise-scale {config.noise_scale:g}",
        f"--samples {config.samples} --seed {config.seed}",
    ]
    if config.learned is not None:
        parts.insert(1, f"--learned {config.learned}")
    if config.object_ranges is not None:
        parts.append(f"--object-ranges {config.object_ranges}")
    # a learned funnel's is stored beside its model, whatever folder is named
    store = "DIR" if config.learned is not None else config.store or "DIR"
    return " ".join([*parts, f"--store {store}"])


def measure_learned(config: FunnelsConfig) -> dict[str, Any]:
    """Measure an SB3 agent as the approach funnel: its margins, its domain, the chain's verify.

    As :func:`measure_evidence` does for a designed funnel: the estimate's
    errors while it runs in the supervisor's chain (full-task episodes), its
    domain from starts in the approach's domain, then ``verify()``.
    """
    if config.learned is None:
        raise ValueError("measure_learned needs config.learned (an agent), got None")
    if config.object_ranges is not None:
        raise ValueError(
            "object_ranges must be omitted with learned: a learned funnel's "
            f"evidence is measured on the default objects, got {config.object_ranges!r}"
        )
    started = time.perf_counter()
    chain = learned_chain(config.learned, config.noise_scale)
    shown = bar(config.episodes + config.samples, "funnels --learned", "run")
    errors = estimate_errors(
        config.episodes,
        MEASUREMENT_SEEDS + config.seed,
        config.noise_scale,
        supervisor=FunnelSupervisor(chain),
        progress=shown.update,
    )
    margin = (
        margins_from_errors(errors)[LEARNED_NAME] if LEARNED_NAME in errors else None
    )
    if margin is None:
        raise RuntimeError(f"{LEARNED_NAME} never ran in {config.episodes} episodes")
    index = GRASP_FUNNELS.index(LEARNED_ROLE)
    chain[index].evidence = {**PROPOSAL, "margin": margin}
    supervisor = FunnelSupervisor(chain)
    domain = measure_domain(
        LEARNED_ROLE,
        config.samples,
        config.seed,
        chain[index],
        config.noise_scale,
        observer_error=margin["speed"],
        dwell=supervisor.dwell,
        progress=shown.update,
    ).as_dict()
    shown.close()
    learned = chain[index]
    return {
        "format": EVIDENCE_FORMAT,
        "model": str(config.learned),
        "model_sha256": file_hash(config.learned),
        "role": LEARNED_ROLE,
        "sensors": sensor_record(default_sensors(config.noise_scale)),
        "noise_scale": config.noise_scale,
        "setting": config.setting().record(),
        "fingerprint": fingerprint(proposed_funnels(), config.setting()),
        "command": _command(config),
        "config": asdict(config),
        "code_version": importlib.metadata.version("funnelgrasp"),
        "margin_quantile": MARGIN_QUANTILE,
        "settle": SETTLE,
        "estimate_errors": errors,
        "verify": supervisor.verify(seed=config.seed).as_dict(),
        "funnels": {
            LEARNED_NAME: {
                "status": "measured",
                "domain": learned.domain.as_dict(),
                "goal": learned.goal.as_dict(),
                "margin": margin,
                "controller": controller_record(learned),
                **domain,
            }
        },
        "seconds": time.perf_counter() - started,
    }


def run_funnels(
    config: FunnelsConfig, out: str | Path, backend: Backend | None = None
) -> dict[str, Any]:
    """Measure the evidence, write ``out/funnels.json``, and with ``store`` the stored file.

    The stored file goes into the folder ``store`` names (a learned funnel's
    beside its model), never elsewhere.

    The folder is checked first and made once the measurement is done: a
    model that is not one is refused before anything is written. ``backend``
    measures the grasp funnels' domains (:func:`measure_evidence`); a learned
    funnel's single domain runs here.
    """
    out = check_writable(out)
    if config.learned is not None:
        record = measure_learned(config)
        record["provenance"] = provenance()
        if config.store:
            path = learned_evidence_path(config.learned, config.noise_scale)
            write_text(path, json.dumps(record, indent=1, allow_nan=False) + "\n")
            record["stored_as"] = str(path)
    else:
        record = measure_evidence(config, backend)
        record["provenance"] = provenance()
    if config.store and config.learned is None:
        record["stored_as"] = str(store_evidence(record, config.label(), config.store))
    out = prepare_output(out)
    write_json(out / "funnels.json", record, with_provenance=False)  # it has its own
    return record


def format_funnels(record: dict[str, Any]) -> str:
    """The composition's verdict, the margins beside the errors, a line per measured domain."""
    verify = record["verify"]
    lines = [
        f"sensors: noise x{record['noise_scale']:g}; relations: "
        + ("all hold" if verify["ok"] else "SOME FAIL")
    ]
    for relation in verify["relations"]:
        verdict = "holds" if relation["holds"] else "FAILS"
        what = (
            f"{relation['source']} prepares {relation['destination']}"
            if relation["kind"] == "prepares"
            else f"{relation['source']} keeps its goal"
        )
        lines.append(f"  {what}: {verdict} (least slack on {relation['tightest']})")
    funnels = list(record["funnels"])
    lines.append(
        f"margins (p{record['margin_quantile']:g} of the estimate's error while each "
        "funnel runs):"
    )
    lines.append(f"  {'feature [unit]':<22} " + " ".join(f"{f:>10}" for f in funnels))
    for name in ESTIMATED:
        values = " ".join(
            f"{record['funnels'][f]['margin'][name]:>10.3g}" for f in funnels
        )
        lines.append(f"  {f'{name} [{FEATURE_UNITS[name]}]':<22} {values}")
    lines.append(
        f"{'funnel':<12} {'reached':>9} {'95% lower':>10}  outcomes (starts reaching "
        "the goal; Clopper–Pearson lower bound of the success rate)"
    )
    for name, d in record["funnels"].items():
        lines.append(
            f"{name:<12} {d['reached']:>4}/{d['samples']:<4} {d['lower_bound']:>10.3f}  "
            f"{d['outcomes']}"
        )
    if "stored_as" in record:
        lines.append(f"stored as {record['stored_as']}")
    return "\n".join(lines)
