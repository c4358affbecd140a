"""A trained SB3 agent as a controller of the single env, for the shared evaluation protocol.

The agent was trained on the batched ``VecEnv`` with observations normalised by
``VecNormalize`` and actions in ``[-1, 1]``. :class:`SB3Policy` undoes both for
one ``gym.make("UnderactuatedFinger-v0")`` env: it normalises each observation
with the saved statistics (frozen), asks the model for its deterministic action
and maps it onto the physical tendon-tension bounds. An agent trained at a
``action_repeat`` acts every ``hold`` calls and holds its action in between,
as its training env did (at the same 1 ms step). It has SB3's ``predict``,
so :func:`funnelgrasp.experiments.evaluate.run_episode` runs it exactly as it
runs the funnel supervisor.
"""

from __future__ import annotations

import copy
import re
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from funnelgrasp.envs.sb3 import rescale_action
from funnelgrasp.rl.hyperparameters import ALGOS, check_env_kwargs
from funnelgrasp.rl.rate import TensionRate
from funnelgrasp.tasks import CONTROL_DT, ENV_ID

__all__ = ["AgentRows", "SB3Policy", "trained_task"]


class SB3Policy:
    """An SB3 model with its observation normalisation, acting in physical units.

    Args:
        model: The SB3 model (its action space is ``[-1, 1]``).
        normalization: The training run's observation statistics
            (:class:`~funnelgrasp.rl.normalization.NormalizationStats`, or
            anything with ``VecNormalize``'s ``normalize_obs``; ``None`` if the
            run did not normalise observations).
        action_low: Physical lower action bound (the env's ``action_space.low``).
        action_high: Physical upper action bound.
        task: The task the model was trained on.
        algo: ``"ppo"`` or ``"sac"``.
        hold: Act every this many env steps (the training's
            ``action_repeat``), holding the action in between.
        tension_rate: If the agent commands tension rates [N/s]
            (:mod:`funnelgrasp.rl.rate`), the fastest; ``None`` if it commands
            the tension.
    """

    def __init__(
        self,
        model: Any,
        normalization: Any | None,
        action_low: np.ndarray,
        action_high: np.ndarray,
        task: str,
        algo: str,
        hold: int = 1,
        tension_rate: float | None = None,
    ) -> None:
        """Keep the model, the statistics and the bounds."""
        if hold < 1:
            raise ValueError(f"hold must be at least 1 step, got {hold!r}")
        self.model = model
        self.normalization = normalization
        self.action_low = np.asarray(action_low, dtype=np.float64)
        self.action_high = np.asarray(action_high, dtype=np.float64)
        self.task = task
        self.algo = algo
        self.hold = int(hold)
        self.rate = (
            None
            if tension_rate is None
            else TensionRate(
                tension_rate, hold * CONTROL_DT, action_low[0], action_high[0]
            )
        )
        self._actor: Any = None  # the deterministic actor (unit_actions)
        self._own = AgentRows(self, 1)  # predict's episode

    @classmethod
    def load(cls, path: str | Path, algo: str | None = None) -> SB3Policy:
        """Load a ``funnelgrasp train`` output: a model, its normalisation, ``config.yaml``.

        Args:
            path: The run's folder (its final ``model.zip``), or one of its
                model files: ``model.zip`` or ``best_model.zip`` (the agent of
                the best evaluation success), or a checkpoint
                (``checkpoints/<algo>_<n>_steps.zip``). The normalisation saved with it
                (``vecnormalize.json``, ``best_vecnormalize.json``,
                ``checkpoints/<algo>_vecnormalize_<n>_steps.json``; plain data)
                and the run's ``config.yaml`` are read from beside it. An
                older run's ``.pkl`` statistics load with a
                :class:`~funnelgrasp.rl.normalization.PickleWarning`.
                The model zip is SB3's, which holds pickled objects: load
                only agents from a source you trust.
            algo: The algorithm expected; the run's ``config.yaml`` says which
                it is, and a mismatch is an error.

        Raises:
            FileNotFoundError: If the model, its normalisation or the run's
                configuration is missing.
            ValueError: If ``algo`` is not the run's algorithm, or the
                normalisation is of another number of observed values.
        """
        from stable_baselines3 import PPO, SAC

        model_path, config_path, normalization_path = _run_files(Path(path))
        config = yaml.safe_load(config_path.read_text())
        trained = _trained_algo(config, model_path, algo)
        model = {"ppo": PPO, "sac": SAC}[trained].load(model_path, device="cpu")
        normalization = _load_normalization(config, model_path, normalization_path)
        if normalization is not None and normalization.shape != tuple(
            model.observation_space.shape
        ):
            raise ValueError(
                f"normalisation {normalization_path} must hold statistics of the "
                f"model's {model.observation_space.shape} observations, got "
                f"{normalization.shape}"
            )
        env_kwargs = config["env_kwargs"]
        space = _checked_action_space(config, model, model_path)
        hold = int(config.get("action_repeat", 1))
        return cls(
            model,
            normalization,
            space.low,
            space.high,
            env_kwargs["task"],
            trained,
            hold,
            config.get("tension_rate"),
        )

    def runtime(self, n: int) -> AgentRows:
        """A fresh run-time state of this agent for ``n`` episodes (one per row)."""
        return AgentRows(self, n)

    def own_runtime(self) -> AgentRows:
        """The run-time state :meth:`predict` runs (one episode)."""
        return self._own

    def start(self, tension: float | None = None) -> None:
        """Begin an episode mid-grasp: decide at the next call, from ``tension`` [N].

        For an agent that commands tension rates, the rate integrates from
        ``tension`` (a handover's held tension) instead of the episode's start
        at the lowest; ``None`` starts as an episode does.
        """
        given = np.nan if tension is None else float(tension)
        self._own.start(np.zeros(1, dtype=np.intp), np.array([given]))

    @property
    def steps_since_decision(self) -> int:
        """Env steps the held action has acted, the current one included (0: none yet)."""
        return int(self._own.since[0])

    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, None]:
        """The physical action for one observation of the env at its 1 ms step.

        Args:
            observation: The env's observation, unnormalised.
            state: Unused (the policies are feed-forward).
            episode_start: True at an episode's first step: the hold restarts.
            deterministic: Use the policy's mean action (the evaluation does);
                ``False`` samples it through SB3's ``predict``.
        """
        first = np.zeros(1, dtype=np.intp)
        if episode_start is not None and np.any(episode_start):
            self._own.start(first, np.array([np.nan]))
        obs = np.asarray(observation, dtype=np.float32).reshape(1, -1)
        action = self._own.act(first, obs, deterministic)
        return action.astype(np.float32).reshape(1), None

    def unit_actions(self, observations: np.ndarray) -> np.ndarray:
        """The model's deterministic actions ``(k, 1)`` in ``[-1, 1]`` for observations ``(k, m)``.

        The observations as the model sees them (normalised, the commanded
        tension appended). Each row is asked on its own, as SB3's
        ``predict`` of one observation asks it (the same numbers, bit for
        bit): a batch of rows goes through other matrix kernels and rounds
        apart in the last bit of ``float32``, and an episode's actions then
        would depend on how many episodes ran beside it.
        """
        import torch as th

        policy = self.model.policy
        rows = np.asarray(observations, dtype=np.float32)
        units = np.empty((rows.shape[0], *self.model.action_space.shape), np.float32)
        if self._actor is None:  # formed once: SB3's predict sets eval mode, so here
            policy.set_training_mode(False)
            self._actor = _deterministic_actor(policy)
        forward = self._actor
        with th.no_grad():
            for k in range(rows.shape[0]):
                action = forward(th.as_tensor(rows[k : k + 1]))
                units[k] = action.numpy().reshape(units.shape[1:])
        # SB3's predict: a squashed policy's actions unscaled, the others clipped
        if policy.squash_output:
            return policy.unscale_action(units)
        space = self.model.action_space
        return np.clip(units, space.low, space.high)


class AgentRows:
    """An agent's run-time state for ``n`` episodes: each one's held action and commanded tension.

    :meth:`act` is one step of every given row: the action held for ``hold``
    steps, then a new one from the observation (the commanded tension
    appended for a rate agent, normalised), each row asked of the model on its
    own (:meth:`SB3Policy.unit_actions`: the numbers SB3's ``predict`` gives
    one observation, whatever the rows beside it). The agent's ``predict``
    and the batched runner both run it.

    Args:
        policy: The agent.
        n: Rows.
    """

    def __init__(self, policy: SB3Policy, n: int) -> None:
        """Allocate; every row starts without an action."""
        self.policy = policy
        self.n = n
        self.held = np.zeros(n, dtype=np.float32)  # the action held [N]
        self.since = np.zeros(n, dtype=np.int64)  # steps it acted (0: none yet)
        self.rate = None
        if policy.rate is not None:  # each row's integrator, the agent's settings
            self.rate = copy.copy(policy.rate)
            self.rate.tension = np.full(n, policy.rate.low)

    def start(self, rows: np.ndarray, tension: np.ndarray | None = None) -> None:
        """Begin in ``rows`` (a new episode, or mid-episode from the tensions held [N]; NaN: none)."""
        self.since[rows] = 0
        if tension is None:
            tension = np.full(np.size(rows), np.nan)
        if self.rate is not None:
            self.rate.reset(rows)
            given = ~np.isnan(tension)
            self.rate.tension[rows[given]] = np.clip(
                tension[given], self.rate.low, self.rate.high
            )

    def act(
        self, rows: np.ndarray, obs: np.ndarray, deterministic: bool = True
    ) -> np.ndarray:
        """The tensions ``(k,)`` [N] of rows ``rows`` for their observations ``obs`` ``(k, m)``."""
        policy = self.policy
        since = self.since[rows]
        holds = (since > 0) & (since < policy.hold)
        self.since[rows[holds]] += 1
        deciding = rows[~holds]
        if deciding.size:
            seen = np.asarray(obs, dtype=np.float32)[~holds]
            if self.rate is not None:
                seen = self.rate.observe(seen, deciding)
            if policy.normalization is not None:
                seen = policy.normalization.normalize_obs(seen)
            if deterministic:
                unit = policy.unit_actions(seen)
            else:
                unit, _ = policy.model.predict(seen, deterministic=False)
            if self.rate is not None:
                action = self.rate.step(unit, deciding)
            else:
                action = rescale_action(unit, policy.action_low, policy.action_high)
            self.held[deciding] = np.asarray(action)[:, 0].astype(np.float32)
            self.since[deciding] = 1
        return self.held[rows].astype(np.float64)


def _deterministic_actor(policy: Any) -> Any:
    """The policy's deterministic action of an observation tensor, as its ``_predict`` forms it.

    For SB3's Gaussian policies (PPO's ``ActorCriticPolicy``, SAC's actor)
    the distribution's mode is the actor's mean (squashed by ``tanh`` for
    SAC): the network's layers are called directly, without building the
    distribution, and for the default MLP (a flattened observation through
    linear layers and ``tanh`` or ReLU) as the same torch functions its
    modules call (the same operations, a fraction of the time). Any other
    policy: its own ``_predict``.
    """
    from stable_baselines3.common.distributions import (
        DiagGaussianDistribution,
        SquashedDiagGaussianDistribution,
    )
    from stable_baselines3.common.policies import ActorCriticPolicy
    from stable_baselines3.sac.policies import SACPolicy

    if type(policy) is ActorCriticPolicy and (
        type(policy.action_dist) is DiagGaussianDistribution
    ):
        layers = _plain_layers(
            policy.pi_features_extractor,
            policy.mlp_extractor.policy_net,
            policy.action_net,
        )
        if layers is not None:
            return layers

        def mean(obs: Any) -> Any:
            features = policy.extract_features(obs, policy.pi_features_extractor)
            return policy.action_net(policy.mlp_extractor.forward_actor(features))

        return mean
    if type(policy) is SACPolicy and (
        type(policy.actor.action_dist) is SquashedDiagGaussianDistribution
    ):
        actor = policy.actor
        layers = _plain_layers(actor.features_extractor, actor.latent_pi, actor.mu)
        if layers is not None:
            return lambda obs: layers(obs).tanh()

        def squashed_mean(obs: Any) -> Any:
            features = actor.extract_features(obs, actor.features_extractor)
            return actor.mu(actor.latent_pi(features)).tanh()

        return squashed_mean
    return lambda obs: policy._predict(obs, deterministic=True)


def _plain_layers(extractor: Any, net: Any, head: Any) -> Any:
    """``head(net(extractor(obs)))`` as the torch functions the modules call, or ``None``.

    Only for SB3's flattening extractor, a ``Sequential`` of linear layers,
    ``tanh`` and ReLU, and a linear head: what the default ``MlpPolicy``
    builds; a float32 observation of one row, already flat, passes the
    extractor unchanged.
    """
    import torch as th
    from stable_baselines3.common.torch_layers import FlattenExtractor

    if type(extractor) is not FlattenExtractor or type(head) is not th.nn.Linear:
        return None
    if type(net) is not th.nn.Sequential:
        return None
    steps = []
    for module in [*net, head]:
        if type(module) is th.nn.Linear:
            steps.append((th.nn.functional.linear, (module.weight, module.bias)))
        elif type(module) is th.nn.Tanh:
            steps.append((th.tanh, ()))
        elif type(module) is th.nn.ReLU:
            steps.append((th.relu, ()))
        else:
            return None

    def forward(obs: Any) -> Any:
        value = obs
        for function, weights in steps:
            value = function(value, *weights)
        return value

    return forward


def trained_task(path: str | Path) -> str:
    """The task a ``funnelgrasp train`` output (or a model in one) was trained on.

    Raises:
        FileNotFoundError: If the model or the run's configuration is missing.
    """
    _, config_path, _ = _run_files(Path(path))
    return str(yaml.safe_load(config_path.read_text())["env_kwargs"]["task"])


def _run_files(path: Path) -> tuple[Path, Path, Path]:
    """The model, the run's ``config.yaml`` and the normalisation saved with the model.

    The normalisation is the ``.json`` if there is one, else an older run's
    ``.pkl`` (the ``.json``'s path if neither exists).

    Args:
        path: A ``funnelgrasp train`` output folder (its ``model.zip``) or a
            model file in one.

    Raises:
        FileNotFoundError: If the model or the run's configuration is missing.
    """
    model_path = path / "model.zip" if path.is_dir() else path
    folder = model_path.parent
    config_path = folder / "config.yaml"
    checkpoint = re.fullmatch(r"(.+)_(\d+)_steps", model_path.stem)
    if checkpoint:  # SB3's CheckpointCallback names: <prefix>_vecnormalize_<n>_steps
        name = f"{checkpoint[1]}_vecnormalize_{checkpoint[2]}_steps"
    else:
        name = model_path.stem.replace("model", "vecnormalize")
    normalization_path = folder / f"{name}.json"
    if not normalization_path.is_file() and (folder / f"{name}.pkl").is_file():
        normalization_path = folder / f"{name}.pkl"
    for needed in (model_path, config_path):
        if not needed.is_file():
            raise FileNotFoundError(
                f"model must be a `funnelgrasp train` output folder or a model.zip "
                f"in one (with config.yaml beside it); {needed} does not exist"
            )
    return model_path, config_path, normalization_path


def _trained_algo(config: dict[str, Any], model_path: Path, algo: str | None) -> str:
    """The run's algorithm, checked against the one expected (``None``: any).

    Raises:
        ValueError: If it is not ``algo`` or not one of :data:`ALGOS`.
    """
    trained = config["run"]["algo"]
    if algo is not None and algo != trained:
        raise ValueError(
            f"model {model_path} was trained with {trained!r}, not {algo!r}"
        )
    if trained not in ALGOS:
        raise ValueError(f"algo must be one of {ALGOS}, got {trained!r}")
    return trained


def _load_normalization(
    config: dict[str, Any], model_path: Path, normalization_path: Path
) -> Any | None:
    """The run's observation statistics, or ``None`` if it did not normalise observations.

    Raises:
        FileNotFoundError: If the run normalised but the statistics are missing.
    """
    from funnelgrasp.rl.normalization import load_normalization

    if not config["normalize"].get("norm_obs", False):
        return None
    if not normalization_path.is_file():
        raise FileNotFoundError(
            f"model {model_path} needs the observation statistics saved with "
            f"it; {normalization_path} does not exist"
        )
    # plain data; a .pkl (an older run's) loads with a PickleWarning
    return load_normalization(normalization_path)


def _checked_action_space(config: dict[str, Any], model: Any, model_path: Path) -> Any:
    """The physical action space of the run's env, once the model is seen to observe it.

    Raises:
        ValueError: If the run's ``env_kwargs`` are not the evaluation's, or the
            model observes another number of values than the env (+1 for a
            tension-rate agent's command).
    """
    import gymnasium as gym

    env_kwargs = config["env_kwargs"]
    check_env_kwargs(env_kwargs)
    env = gym.make(ENV_ID, **env_kwargs)
    space = env.action_space
    extra = 0 if config.get("tension_rate") is None else 1  # the commanded tension
    if env.observation_space.shape[0] + extra != model.observation_space.shape[0]:
        raise ValueError(
            f"model {model_path} must observe the env's {env.observation_space.shape[0]} "
            f"values (+{extra}: its tension command), got "
            f"{model.observation_space.shape[0]}"
        )
    env.close()
    return space
