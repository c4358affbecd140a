"""Many episodes of any policy at once, over the batched env: the one episode runner.

:func:`run_episodes` runs a policy's episodes ``N`` at a time on one
:class:`~funnelgrasp.envs.core.FingerBatch`: each finger runs one episode
after another on its own clock, and when an episode ends its finger is reset
with the next seed, so the batch stays full until the seeds run out. What
decides each step is the policy's run-time state for the ``N`` fingers
(:func:`policy_path` says which):

- a policy with ``runtime(n)`` (the switching policies, whose rules and laws
  are compiled, and the trained agents): all fingers at once, through the
  same code its own ``predict`` runs for one episode;
- an SB3 model itself (its ``predict`` takes rows);
- anything else with SB3's ``predict``: one episode at a time (``N = 1``),
  and the runner says so when it starts.

Each episode's record (:func:`~.record.episode_record`) says which code ran
it. :func:`run_episode` is one episode on a single env.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
import numpy.typing as npt

from funnelgrasp.envs.core import FingerBatch
from funnelgrasp.envs.pushes import PushConfig, Pushes, PushSchedule
from funnelgrasp.runner.record import (
    STEADY_WINDOW,
    EpisodeMetrics,
    episode_record,
    metrics_step,
)
from funnelgrasp.tasks import OBS_FORCE_REFERENCE, OBS_TARGET, PHASES, task_spec

__all__ = ["STOP_EVERY", "PolicyPath", "policy_path", "run_episode", "run_episodes"]

Array = npt.NDArray[np.float64]

#: steps between two questions to ``run_episodes``' ``stop``
STOP_EVERY = 50
_STABILIZE = PHASES.index("stabilize")


@dataclass(frozen=True)
class PolicyPath:
    """How the runner runs a policy.

    Attributes:
        kind: ``"rows"`` (its own run-time rows: many episodes at once),
            ``"model"`` (an SB3 model's batched ``predict``) or ``"single"``
            (its ``predict``, one episode at a time).
        compiled: Whether its decisions are compiled code (the rule and every
            law it was seen to run; an agent's forward is torch, per row).
        slow: What runs row by row in Python (the line the runner prints).
        laws: The laws it was seen to run, and whether each is compiled.
    """

    kind: str
    compiled: bool
    slow: tuple[str, ...] = ()
    laws: dict[str, bool] = field(default_factory=dict)

    @property
    def batched(self) -> bool:
        """Whether many episodes run at once."""
        return self.kind != "single"

    def as_dict(self) -> dict[str, Any]:
        """For the records."""
        return {"kind": self.kind, "compiled": self.compiled, "laws": dict(self.laws)}


def _is_sb3_model(policy: Any) -> bool:
    """Whether ``policy`` is an SB3 model (asked without importing SB3)."""
    module = sys.modules.get("stable_baselines3.common.base_class")
    return module is not None and isinstance(policy, module.BaseAlgorithm)


def policy_path(policy: Any) -> PolicyPath:
    """How :func:`run_episodes` runs ``policy`` (see the module).

    For a switching policy, its rule and the law of every choice (each built
    once from an empty observation) say whether it is compiled.
    """
    if hasattr(policy, "runtime"):
        probe = getattr(policy, "compiled_path", None)
        if probe is None:  # an agent: its forward per row, in torch
            return PolicyPath("rows", False)
        slow, laws = probe()
        return PolicyPath("rows", not slow and all(laws.values()), tuple(slow), laws)
    if _is_sb3_model(policy):
        return PolicyPath("model", False)
    if not callable(getattr(policy, "predict", None)):
        raise ValueError(
            "policy must have SB3's predict(obs, state, episode_start, "
            f"deterministic), got {type(policy).__name__}"
        )
    name = f"{type(policy).__name__}.predict (one episode at a time)"
    return PolicyPath("single", False, (name,))


class _ModelRuntime:
    """An SB3 model's rows: its ``predict`` of the rows' observations (stateless)."""

    def __init__(self, model: Any, n: int) -> None:
        self.model = model

    def start(self, rows: npt.NDArray[np.intp]) -> None:
        del rows  # a feed-forward model keeps nothing per episode

    def act(self, rows: npt.NDArray[np.intp], obs: Array) -> Array:
        action, _ = self.model.predict(obs.astype(np.float32), deterministic=True)
        return np.asarray(action, dtype=np.float64).reshape(rows.size, -1)


class _PredictRuntime:
    """A policy with SB3's ``predict`` only: one episode at a time (one row)."""

    def __init__(self, policy: Any, n: int) -> None:
        if n != 1:
            raise ValueError(f"a policy without runtime() runs one row, got {n}")
        self.policy = policy
        self._starting = True

    def start(self, rows: npt.NDArray[np.intp]) -> None:
        self._starting = True

    def act(self, rows: npt.NDArray[np.intp], obs: Array) -> Array:
        action, _ = self.policy.predict(
            obs[0], episode_start=self._starting, deterministic=True
        )
        self._starting = False
        return np.asarray(action, dtype=np.float64).reshape(1, -1)

    def active_name(self, i: int) -> str:
        return str(getattr(self.policy, "active", ""))

    def switch_log(self, i: int) -> list[dict[str, Any]]:
        log = getattr(self.policy, "switch_log", None)
        return log() if callable(log) else []


def _runtime(policy: Any, path: PolicyPath, n: int) -> Any:
    """The run-time rows the runner drives for ``policy``."""
    if path.kind == "model":
        return _ModelRuntime(policy, n)
    if path.kind == "single":
        return _PredictRuntime(policy, n)
    return policy.runtime(n)


def _announce(path: PolicyPath) -> None:
    """One line on stderr when part of a policy runs row by row in Python."""
    if path.slow:
        print(
            f"funnelgrasp: {', '.join(path.slow)} runs row by row in Python (slow path)",
            file=sys.stderr,
        )


def run_episodes(
    policy: Any,
    batch: FingerBatch,
    seeds: Sequence[int | tuple[int, dict[str, Any]]],
    *,
    pushes: PushConfig | None = None,
    on_episode: Callable[[int, dict[str, Any]], None] | None = None,
    stop: Callable[[], bool] | None = None,
    on_step: Callable[[Array, dict[str, Any]], None] | None = None,
    runtime: Any = None,
    quiet: bool = False,
    max_steps: int | None = None,
    judge: Callable[..., dict[int, dict[str, Any]]] | None = None,
) -> list[dict[str, Any]]:
    """The episodes of ``policy`` reset with ``seeds``, ``batch.num_envs`` at a time.

    Args:
        policy: Anything with SB3's ``predict`` (see the module for how it runs).
        batch: At most ``len(seeds)`` fingers (``make_batch``, truncating as
            the single env's time limit does); one finger for a policy that
            runs one episode at a time.
        seeds: Episode ``k`` resets with ``seeds[k]``: a seed, or ``(seed,
            options)`` for a reset with options (a start state).
        pushes: Push each episode as :class:`~funnelgrasp.envs.pushes.Pushes`
            with this configuration does.
        on_episode: Called with ``(k, record)`` as each episode ends (in the
            order they end).
        stop: Asked every :data:`STOP_EVERY` steps; ``True`` stops the run as
            Ctrl-C does (the episodes ended so far have been handed on).
        on_step: With one finger: called after every step with its
            observation and info (``info["controller"]``: the running choice).
        runtime: The run-time rows to drive (a policy's own, for
            :func:`run_episode`); the policy's fresh ones if ``None``, so the
            policy is left as it was.
        quiet: Do not print the line that says a policy runs in Python.
        max_steps: Truncate an episode after this many steps, where the
            batch does not (a single env's time limit is its wrapper's).
        judge: Decides when an episode ends and what its record is, instead
            of the env's ends and :func:`~.record.episode_record`:
            ``judge(rows, episodes, obs, info, steps, over)`` after every step
            (the running fingers, the indices into ``seeds`` they run, their
            observations, the batch's info, their steps, whether the env
            ended them) returns ``{row: record}`` for the rows that end now.

    Returns:
        The records in the order of ``seeds``.

    Raises:
        KeyboardInterrupt: When ``stop()`` says so.
        ValueError: If the policy has no ``predict`` or the batch does not fit.
        MissingEvidence: If the policy checks the env (``policy.check(batch)``,
            the funnel supervisor) and its evidence does not hold for it.
    """
    path = _checked_path(policy, batch, len(seeds))
    if not seeds:
        return []
    check = getattr(policy, "check", None)
    if callable(check):  # the evidence it runs on must hold for this env
        check(batch)
    if not quiet:
        _announce(path)
    run = _Run(
        policy,
        runtime or _runtime(policy, path, batch.num_envs),
        path,
        batch,
        [(int(s), None) if np.isscalar(s) else (int(s[0]), s[1]) for s in seeds],
        pushes,
        on_step,
        max_steps,
        judge,
    )
    return run.until_done(len(seeds), on_episode, stop)


def _checked_path(policy: Any, batch: FingerBatch, seeds: int) -> PolicyPath:
    """How ``policy`` runs, once the batch is seen to fit it and the seeds.

    Raises:
        ValueError: If the batch holds more fingers than seeds, or more than
            one for a policy that runs one episode at a time.
    """
    path = policy_path(policy)
    if not 1 <= batch.num_envs <= max(1, seeds):
        raise ValueError(
            f"batch must hold 1 to {seeds} fingers (the seeds), got {batch.num_envs}"
        )
    if not path.batched and batch.num_envs != 1:
        raise ValueError(
            f"batch must hold 1 finger for {path.slow[0]}, got {batch.num_envs}"
        )
    return path


def run_episode(
    env: Any,
    policy: Any,
    seed: int,
    on_step: Callable[[Array, dict[str, Any]], None] | None = None,
) -> dict[str, Any]:
    """One episode of ``policy`` on the single env ``env`` reset with ``seed``: its record.

    The episode runs on the env's own finger, through the policy's own
    ``predict`` state (after it, ``policy.switches`` shows its log); a
    :class:`~funnelgrasp.envs.pushes.Pushes` wrapper's pushes act.

    Args:
        env: A single env (``gym.make``), maybe wrapped in ``Pushes``.
        policy: Anything with SB3's ``predict``.
        seed: The reset's seed.
        on_step: Called after every step with the observation and ``info``
            (the demo records its trace and frames through it).
    """
    pushes = _push_config(env)
    own = getattr(policy, "own_runtime", None)
    runtime = own() if callable(own) else None
    if runtime is None and policy_path(policy).kind == "single":
        runtime = _PredictRuntime(policy, 1)
    (record,) = run_episodes(
        policy,
        env.unwrapped.batch,
        [seed],
        pushes=pushes,
        on_step=on_step,
        runtime=runtime,
        quiet=True,
        max_steps=_time_limit(env),
    )
    return record


def _time_limit(env: Any) -> int | None:
    """The steps after which ``env``'s time limit truncates an episode (``None``: never)."""
    spec = getattr(env, "spec", None)
    if spec is not None and spec.max_episode_steps is not None:
        return int(spec.max_episode_steps)
    return env.unwrapped.batch.max_episode_steps


def _push_config(env: Any) -> PushConfig | None:
    """The pushes of a :class:`~funnelgrasp.envs.pushes.Pushes` wrapper around ``env``, if any."""
    while isinstance(env, gym.Wrapper):
        if isinstance(env, Pushes):
            return env.config
        env = env.env
    return None


class _Run:
    """The state of :func:`run_episodes`' fingers, and one step of them all."""

    def __init__(
        self,
        policy: Any,
        runtime: Any,
        path: PolicyPath,
        batch: FingerBatch,
        seeds: list[tuple[int, dict[str, Any] | None]],
        pushes: PushConfig | None,
        on_step: Callable[[Array, dict[str, Any]], None] | None,
        max_steps: int | None = None,
        judge: Callable[..., dict[int, dict[str, Any]]] | None = None,
    ) -> None:
        n = batch.num_envs
        self.max_steps, self.judge = max_steps, judge
        self.policy, self.runtime, self.path = policy, runtime, path
        self.batch, self.seeds, self.on_step = batch, seeds, on_step
        self.bound = float(batch.action_high.max())
        self.metrics = EpisodeMetrics(
            n, max(1, round(STEADY_WINDOW / batch.control_dt))
        )
        self.schedules = (
            None
            if pushes is None
            else [PushSchedule(pushes, batch.control_dt) for _ in range(n)]
        )
        # each schedule's push as arrays: its steps [first, last), its force and
        # the force acting now; the phase it last saw (PHASES' index)
        self._push_steps = np.full((n, 2), -1, dtype=np.int64)
        self._push_force = np.zeros(n)
        self._push_applied = np.zeros(n)
        self._phase = np.full(n, -1, dtype=np.int64)
        self.episode = np.zeros(n, dtype=np.int64)  # the index into seeds each runs
        self.steps = np.zeros(n, dtype=np.int64)  # each episode's steps so far
        self.running = np.ones(n, dtype=bool)
        self.next_episode = 0
        self.steps_taken = 0
        self.obs = np.zeros((n, batch.observation_low.size))
        self._begin(np.arange(n))

    def until_done(
        self,
        count: int,
        on_episode: Callable[[int, dict[str, Any]], None] | None,
        stop: Callable[[], bool] | None,
    ) -> list[dict[str, Any]]:
        """Advance until every episode has ended: the records in the seeds' order."""
        records: list[dict[str, Any] | None] = [None] * count
        while self.running.any():
            if stop is not None and self.steps_taken % STOP_EVERY == 0 and stop():
                raise KeyboardInterrupt
            for k, record in self.advance():
                records[k] = record
                if on_episode is not None:
                    on_episode(k, record)
        return [r for r in records if r is not None]

    def _begin(self, rows: npt.NDArray[np.intp]) -> None:
        """Reset the fingers ``rows`` with the next seeds: new episodes there."""
        take = self.next_episode
        self.next_episode += rows.size
        self.episode[rows] = np.arange(take, take + rows.size)
        starts = [self.seeds[k] for k in self.episode[rows].tolist()]
        seeds = [seed for seed, _ in starts]
        batch = self.batch
        if any(options is not None for _, options in starts):
            for i, (seed, options) in zip(rows.tolist(), starts, strict=True):
                batch.reset_seeded([i], [seed], options)
        else:
            batch.reset_seeded(rows.tolist(), seeds)
        self.obs[rows] = batch.observation()[rows]
        self.metrics.reset(
            rows, self.obs[rows, OBS_FORCE_REFERENCE], self.obs[rows, OBS_TARGET]
        )
        if self.schedules is not None:
            phases = batch.info()["phase"]
            self._phase[rows] = batch.phase[rows]
            for i, seed in zip(rows.tolist(), seeds, strict=True):
                self.schedules[i].reset(seed, str(phases[i]))
                self._sync_push(i)
        start = self.runtime.start
        if self.judge is not None:  # a judged run's rows know which start they run
            start(rows, self.episode[rows])
        else:
            start(rows)
        self.steps[rows] = 0

    def advance(self) -> list[tuple[int, dict[str, Any]]]:
        """One control period of every running finger: the ``(k, record)`` of episodes that end."""
        batch = self.batch
        live = np.flatnonzero(self.running)
        action = np.zeros((batch.num_envs, batch.action_low.size), dtype=np.float32)
        decided = np.asarray(self.runtime.act(live, self.obs[live]))
        action[live] = decided.reshape(live.size, -1).astype(np.float32)
        if self.schedules is not None:
            self._push(live)
        # the fingers whose episodes are over and have no seed left wait
        waiting = None if live.size == self.running.size else self.running
        obs, _, terminated, truncated = batch.step(action, active=waiting)
        self._record_metrics()
        ended = self.running & (terminated | truncated)
        info = batch.info() if ended.any() else None
        if self.schedules is not None:  # a phase begun draws its push
            self._after_pushes(live)
        self.obs = obs.astype(np.float64)
        self.steps += 1
        self.steps_taken += 1
        if self.max_steps is not None:
            ended |= self.running & (self.steps >= self.max_steps)
            if info is None and ended.any():
                info = batch.info()
        if self.on_step is not None:
            step_info = batch.info_of(0)
            step_info["controller"] = self._active(0)
            self.on_step(self.obs[0].copy(), step_info)
        if self.judge is not None:
            judged = self.judge(
                live, self.episode[live], self.obs[live], batch.info(),
                self.steps[live], (terminated | truncated)[live],
            )  # fmt: skip
            ended = np.zeros_like(self.running)
            ended[list(judged)] = True
            finished = [(int(self.episode[i]), judged[i]) for i in sorted(judged)]
        else:
            finished = [
                (int(self.episode[i]), self._record(info, i))
                for i in np.flatnonzero(ended).tolist()
            ]
        rows = np.flatnonzero(ended)
        fresh = rows[: max(0, len(self.seeds) - self.next_episode)]
        if fresh.size:
            self._begin(fresh)
        self.running[rows[fresh.size :]] = False  # no seed left for them
        return finished

    def _record_metrics(self) -> None:
        """After a step: the metrics of the episodes still running."""
        batch, m = self.batch, self.metrics
        metrics_step(
            self.running,
            batch.contact_force,
            batch.time,
            batch.applied_action,
            batch.phase,
            batch.limits.touch_force,
            self.bound,
            batch.control_dt,
            _STABILIZE if task_spec(batch.task).stabilizes else -1,
            m.contact_at,
            m.peak,
            m.effort,
            m.force_reference,
            m.stabilize_errors,
            m.stabilize_count,
        )

    def _active(self, i: int) -> str:
        name = getattr(self.runtime, "active_name", None)
        return name(i) if callable(name) else ""

    def _push(self, live: npt.NDArray[np.intp]) -> None:
        """The pushes that act during this step (``Pushes.step``: each schedule's ``force_at``)."""
        steps = self.steps[live]
        inside = (self._push_steps[live, 0] <= steps) & (
            steps < self._push_steps[live, 1]
        )
        force = np.where(inside, self._push_force[live], 0.0)
        for j in np.flatnonzero(force != self._push_applied[live]).tolist():
            i = int(live[j])
            self.batch.push(i, (0.0, float(force[j])))
            self.schedules[i].applied = self._push_applied[i] = float(force[j])

    def _after_pushes(self, live: npt.NDArray[np.intp]) -> None:
        """A phase begun draws its push (``PushSchedule.after_step``)."""
        phases, times = self.batch.phase, self.batch.time
        for i in live[phases[live] != self._phase[live]].tolist():
            self._phase[i] = phases[i]
            phase = PHASES[phases[i]] if phases[i] >= 0 else "free"
            self.schedules[i].after_step(phase, float(times[i]))
            self._sync_push(i)

    def _sync_push(self, i: int) -> None:
        """Finger ``i``'s schedule's push window and force, and what acts, as arrays."""
        schedule = self.schedules[i]
        window = schedule.window
        first, last, force = (-1, -1, 0.0) if window is None else window
        self._push_steps[i] = first, last
        self._push_force[i] = force
        self._push_applied[i] = schedule.applied

    def _record(self, info: dict[str, np.ndarray], i: int) -> dict[str, Any]:
        """Finger ``i``'s episode's record."""
        metrics = self.metrics
        contact_at = float(metrics.contact_at[i])
        position = float(info["object_position"][i])
        log = getattr(self.runtime, "switch_log", None)
        describe = getattr(self.runtime, "describe", None)
        path = self.path.as_dict()
        if callable(describe):
            ran = describe(i)
            path.update(compiled=ran["path"] == "compiled", rule=ran["rule"])
            path["laws"] = ran["laws"]
        return episode_record(
            seed=self.seeds[int(self.episode[i])][0],
            termination_reason=str(info["termination_reason"][i]),
            phase=str(info["phase"][i]) if "phase" in info else "free",
            active=self._active(i),
            duration=float(info["time"][i]),
            time_to_contact=None if math.isnan(contact_at) else contact_at,
            peak_force=float(metrics.peak[i]),
            force_reference=float(metrics.force_reference[i]),
            steady_force_error=metrics.steady_error(i),
            manipulation_error=abs(position - float(metrics.target[i]))
            if task_spec(self.batch.task).manipulates
            else None,
            control_effort=float(metrics.effort[i]),
            switches=log(i) if callable(log) else [],
            pushes=[] if self.schedules is None else list(self.schedules[i].pushes),
            path=path,
        )
