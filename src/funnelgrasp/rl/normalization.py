"""An agent's observation normalisation as plain data, not a pickle.

SB3's ``VecNormalize.save`` pickles the whole wrapper, and unpickling a file
runs whatever code it names: a normalisation file from elsewhere could do
anything when loaded. The statistics are a few numbers, so the project saves
them as JSON (``vecnormalize.json``): the running mean, variance and count of
the observations and of the discounted return, and ``VecNormalize``'s
settings. :class:`NormalizationStats` normalises observations exactly as
``VecNormalize.normalize_obs`` does; :func:`to_vec_normalize` and
:func:`from_vec_normalize` convert to and from SB3's wrapper (training resumes
on it).

An older run's ``vecnormalize.pkl`` still loads (:func:`load_normalization`),
with a :class:`PickleWarning`; ``python -m funnelgrasp.rl.normalization
FILE.pkl ...`` converts such files to JSON beside them.
"""

from __future__ import annotations

import argparse
import math
import sys
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from funnelgrasp.results import write_json

__all__ = [
    "FORMAT",
    "NormalizationStats",
    "PickleWarning",
    "from_vec_normalize",
    "load_normalization",
    "save_normalization",
    "to_vec_normalize",
]

#: what a statistics file says it is (its ``format``), and the layout's version
FORMAT = {"kind": "VecNormalize statistics", "version": 1}


class PickleWarning(UserWarning):
    """A pickle was loaded: its code ran. Only files from a trusted source are safe."""


@dataclass(frozen=True)
class NormalizationStats:
    """``VecNormalize``'s statistics and settings, frozen.

    Attributes:
        obs_mean: Running mean of each observed value.
        obs_var: Running variance of each observed value.
        obs_count: Samples behind the observation statistics (SB3 starts it
            at ``1e-4``).
        ret_mean: Running mean of the discounted return.
        ret_var: Running variance of the discounted return (the reward is
            divided by its square root when ``norm_reward``).
        ret_count: Samples behind the return statistics.
        clip_obs: Normalised observations are clipped to ``[-clip_obs, clip_obs]``.
        clip_reward: Normalised rewards are clipped to ``[-clip_reward, clip_reward]``.
        epsilon: Added to the variances before their square root.
        gamma: Discount of the return whose statistics scale the reward.
        norm_obs: Whether observations are normalised.
        norm_reward: Whether rewards are normalised (training only).
    """

    obs_mean: np.ndarray
    obs_var: np.ndarray
    obs_count: float
    ret_mean: float
    ret_var: float
    ret_count: float
    clip_obs: float
    clip_reward: float
    epsilon: float
    gamma: float
    norm_obs: bool
    norm_reward: bool

    def __post_init__(self) -> None:
        """Validate: the same number of means and variances, finite, variances ≥ 0."""
        mean = np.asarray(self.obs_mean, dtype=np.float64)
        var = np.asarray(self.obs_var, dtype=np.float64)
        if mean.ndim != 1 or var.shape != mean.shape:
            raise ValueError(
                f"obs_mean and obs_var must be vectors of one length, got shapes "
                f"{mean.shape} and {var.shape}"
            )
        if not (np.all(np.isfinite(mean)) and np.all(np.isfinite(var))):
            raise ValueError(
                "obs_mean and obs_var must be finite, got non-finite values"
            )
        if np.any(var < 0):
            raise ValueError(f"obs_var must be non-negative, got {var.tolist()}")
        object.__setattr__(self, "obs_mean", mean)
        object.__setattr__(self, "obs_var", var)
        for name in ("obs_count", "ret_count", "clip_obs", "clip_reward", "epsilon"):
            value = getattr(self, name)
            if isinstance(value, bool) or not (
                isinstance(value, int | float | np.floating | np.integer)
                and math.isfinite(value)
                and value > 0
            ):
                raise ValueError(f"{name} must be a positive number, got {value!r}")
        for name in ("ret_mean", "ret_var", "gamma"):
            value = getattr(self, name)
            if isinstance(value, bool) or not (
                isinstance(value, int | float | np.floating | np.integer)
                and math.isfinite(value)
            ):
                raise ValueError(f"{name} must be a finite number, got {value!r}")
        if self.ret_var < 0:
            raise ValueError(f"ret_var must be non-negative, got {self.ret_var!r}")
        for name in ("norm_obs", "norm_reward"):
            if not isinstance(getattr(self, name), bool | np.bool_):
                raise ValueError(
                    f"{name} must be true or false, got {getattr(self, name)!r}"
                )

    @property
    def shape(self) -> tuple[int, ...]:
        """The shape of one observation."""
        return self.obs_mean.shape

    def normalize_obs(self, obs: np.ndarray) -> np.ndarray:
        """``obs`` normalised as ``VecNormalize.normalize_obs`` does it (frozen statistics).

        Args:
            obs: One observation or a batch (the last axis the values).

        Returns:
            ``clip((obs - mean) / sqrt(var + epsilon), ±clip_obs)`` as
            ``float32``, or a copy of ``obs`` if observations are not normalised.
        """
        if not self.norm_obs:
            return np.array(obs, copy=True)
        # float64 arithmetic then float32, as SB3's (same numbers, bit for bit)
        scaled = (obs - self.obs_mean) / np.sqrt(self.obs_var + self.epsilon)
        return np.clip(scaled, -self.clip_obs, self.clip_obs).astype(np.float32)

    def as_data(self) -> dict[str, Any]:
        """The statistics as plain JSON data (floats exact: JSON keeps every bit)."""
        return {
            "format": dict(FORMAT),
            "obs_rms": {
                "mean": self.obs_mean.tolist(),
                "var": self.obs_var.tolist(),
                "count": float(self.obs_count),
            },
            "ret_rms": {
                "mean": float(self.ret_mean),
                "var": float(self.ret_var),
                "count": float(self.ret_count),
            },
            "clip_obs": float(self.clip_obs),
            "clip_reward": float(self.clip_reward),
            "epsilon": float(self.epsilon),
            "gamma": float(self.gamma),
            "norm_obs": bool(self.norm_obs),
            "norm_reward": bool(self.norm_reward),
        }

    @classmethod
    def from_data(
        cls, data: dict[str, Any], source: str = "data"
    ) -> NormalizationStats:
        """Read :meth:`as_data`'s layout back.

        Args:
            data: The mapping (a statistics file's JSON).
            source: What it came from, for the messages.

        Raises:
            ValueError: If ``data`` is not such statistics, or of another
                layout's version.
        """
        if not isinstance(data, dict) or data.get("format") != FORMAT:
            found = data.get("format") if isinstance(data, dict) else type(data)
            raise ValueError(
                f"{source} must hold {FORMAT['kind']} of format {FORMAT}, got "
                f"format {found!r}"
            )
        try:
            return cls(
                obs_mean=np.asarray(data["obs_rms"]["mean"], dtype=np.float64),
                obs_var=np.asarray(data["obs_rms"]["var"], dtype=np.float64),
                obs_count=data["obs_rms"]["count"],
                ret_mean=data["ret_rms"]["mean"],
                ret_var=data["ret_rms"]["var"],
                ret_count=data["ret_rms"]["count"],
                clip_obs=data["clip_obs"],
                clip_reward=data["clip_reward"],
                epsilon=data["epsilon"],
                gamma=data["gamma"],
                norm_obs=data["norm_obs"],
                norm_reward=data["norm_reward"],
            )
        except (KeyError, TypeError) as error:
            raise ValueError(
                f"{source} must hold obs_rms, ret_rms (mean, var, count), clip_obs, "
                f"clip_reward, epsilon, gamma, norm_obs and norm_reward; missing or "
                f"malformed: {error}"
            ) from error


def from_vec_normalize(venv: Any) -> NormalizationStats:
    """The statistics and settings of an SB3 ``VecNormalize`` (the reverse of :func:`to_vec_normalize`).

    Raises:
        ValueError: For a ``VecNormalize`` of dict observations
            (``norm_obs_keys``): the finger's observations are one vector.
    """
    state = vars(venv)  # not getattr: an unpickled VecNormalize has no venv to ask
    if state.get("norm_obs_keys") is not None:
        raise ValueError(
            f"VecNormalize must normalise one observation vector, got dict "
            f"observations (norm_obs_keys={state['norm_obs_keys']!r})"
        )
    obs_rms, ret_rms = state["obs_rms"], state["ret_rms"]
    return NormalizationStats(
        obs_mean=np.array(obs_rms.mean, dtype=np.float64),
        obs_var=np.array(obs_rms.var, dtype=np.float64),
        obs_count=float(obs_rms.count),
        ret_mean=float(ret_rms.mean),
        ret_var=float(ret_rms.var),
        ret_count=float(ret_rms.count),
        clip_obs=float(state["clip_obs"]),
        clip_reward=float(state["clip_reward"]),
        epsilon=float(state["epsilon"]),
        gamma=float(state["gamma"]),
        norm_obs=bool(state["norm_obs"]),
        norm_reward=bool(state["norm_reward"]),
    )


def to_vec_normalize(
    stats: NormalizationStats, venv: Any, *, training: bool = False
) -> Any:
    """``venv`` under an SB3 ``VecNormalize`` holding ``stats``.

    Args:
        stats: The statistics and settings.
        venv: The VecEnv to wrap (its observations of ``stats.shape``).
        training: Update the statistics as it steps (a resumed training);
            ``False`` keeps them frozen, as an evaluation does.

    Raises:
        ValueError: If ``venv`` observes another shape than the statistics.
    """
    from stable_baselines3.common.vec_env import VecNormalize

    if tuple(venv.observation_space.shape) != stats.shape:
        raise ValueError(
            f"venv must observe the statistics' shape {stats.shape}, got "
            f"{tuple(venv.observation_space.shape)}"
        )
    wrapped = VecNormalize(
        venv,
        training=training,
        norm_obs=bool(stats.norm_obs),
        norm_reward=bool(stats.norm_reward),
        clip_obs=float(stats.clip_obs),
        clip_reward=float(stats.clip_reward),
        gamma=float(stats.gamma),
        epsilon=float(stats.epsilon),
    )
    wrapped.obs_rms.mean = stats.obs_mean.copy()
    wrapped.obs_rms.var = stats.obs_var.copy()
    wrapped.obs_rms.count = float(stats.obs_count)
    wrapped.ret_rms.mean = np.asarray(stats.ret_mean, dtype=np.float64)
    wrapped.ret_rms.var = np.asarray(stats.ret_var, dtype=np.float64)
    wrapped.ret_rms.count = float(stats.ret_count)
    return wrapped


def save_normalization(path: str | Path, stats: NormalizationStats | Any) -> Path:
    """Write statistics (or a ``VecNormalize``'s) as JSON, atomically, with provenance.

    Returns:
        The path written.
    """
    if not isinstance(stats, NormalizationStats):
        stats = from_vec_normalize(stats)
    return write_json(path, stats.as_data())


def load_normalization(path: str | Path) -> NormalizationStats:
    """Read a statistics file: JSON, or an older run's SB3 pickle (with a warning).

    Args:
        path: A ``.json`` written by :func:`save_normalization`, or a ``.pkl``
            written by ``VecNormalize.save``.

    Raises:
        FileNotFoundError: If the file does not exist.
        ValueError: If it is neither, or not such statistics.
    """
    import json

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"normalisation statistics {path} do not exist")
    if path.suffix == ".json":
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except json.JSONDecodeError as error:
            raise ValueError(f"{path} must be JSON, got: {error}") from error
        return NormalizationStats.from_data(data, str(path))
    if path.suffix == ".pkl":
        warnings.warn(
            f"{path} is a pickle (SB3's VecNormalize.save): loading it runs any "
            "code it holds, so load only files from a source you trust; "
            f"`python -m funnelgrasp.rl.normalization {path}` converts it to JSON",
            PickleWarning,
            stacklevel=2,
        )
        import pickle

        # statistics only: VecNormalize unpickles without an env (its load() needs one)
        with path.open("rb") as file:
            venv = pickle.load(file)  # warned above
        return from_vec_normalize(venv)
    raise ValueError(
        f"normalisation statistics must be a .json (or an older run's .pkl), got {path}"
    )


def convert(paths: Sequence[str | Path], *, overwrite: bool = False) -> list[Path]:
    """Write each ``.pkl``'s statistics as the ``.json`` beside it.

    Args:
        paths: ``VecNormalize.save`` pickles.
        overwrite: Replace a ``.json`` that exists already.

    Returns:
        The JSON files written.

    Raises:
        FileExistsError: If a ``.json`` exists and not ``overwrite`` (none is
            written then).
        ValueError: If a path is not a ``.pkl``.
    """
    targets = []
    for path in map(Path, paths):
        if path.suffix != ".pkl":
            raise ValueError(f"paths must be .pkl files, got {path}")
        target = path.with_suffix(".json")
        if target.exists() and not overwrite:
            raise FileExistsError(
                f"{target} exists: --overwrite to replace it (nothing was converted)"
            )
        targets.append((path, target))
    written = []
    for path, target in targets:
        with warnings.catch_warnings():  # the user named these files to convert
            warnings.simplefilter("ignore", PickleWarning)
            stats = load_normalization(path)
        written.append(save_normalization(target, stats))
    return written


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m funnelgrasp.rl.normalization FILE.pkl ...``: convert pickles to JSON."""
    parser = argparse.ArgumentParser(
        prog="python -m funnelgrasp.rl.normalization",
        description="Convert SB3 VecNormalize pickles to the JSON statistics beside "
        "them (FILE.pkl -> FILE.json). Unpickling runs the file's code: convert "
        "only files from a source you trust.",
    )
    parser.add_argument("paths", nargs="+", help="VecNormalize.save pickles (.pkl)")
    parser.add_argument(
        "--overwrite", action="store_true", help="replace JSON files that exist"
    )
    parser.add_argument(
        "--remove", action="store_true", help="remove each pickle once converted"
    )
    args = parser.parse_args(argv)
    try:
        written = convert(args.paths, overwrite=args.overwrite)
    except (OSError, ValueError) as error:
        parser.error(str(error))
    for source, target in zip(args.paths, written, strict=True):
        if args.remove:
            Path(source).unlink()
        print(f"{source} -> {target}" + (" (pickle removed)" if args.remove else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
