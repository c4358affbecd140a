"""Observation statistics as plain data: exact round trips, the shipped agents unchanged, pickles warned."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from stable_baselines3.common.vec_env import VecNormalize

from funnelgrasp.rl import SB3Policy, make_vec_env
from funnelgrasp.rl.normalization import (
    NormalizationStats,
    PickleWarning,
    convert,
    from_vec_normalize,
    load_normalization,
    save_normalization,
    to_vec_normalize,
)

ROOT = Path(__file__).resolve().parents[2]
POLICIES = ROOT / "policies"
SHIPPED_ACTIONS = Path(__file__).resolve().parent / "data" / "shipped_actions.json"
WRAPPERS = [
    {"funnelgrasp.rl.rate.ActionRepeatVecEnv": {"repeat": 10}},
    {"funnelgrasp.rl.rate.TensionRateVecEnv": {"max_rate": 20.0}},
]


def _venv(seed: int = 0):
    return make_vec_env({"task": "approach"}, 2, seed, vec_env_wrapper=WRAPPERS)


def _trained_statistics() -> VecNormalize:
    """A VecNormalize whose statistics moved: some random steps of the finger."""
    venv = VecNormalize(_venv(), gamma=0.97, clip_obs=3.0, norm_reward=True)
    venv.reset()
    rng = np.random.default_rng(0)
    for _ in range(30):
        venv.step(rng.uniform(-1, 1, (2, 1)).astype(np.float32))
    return venv


def _fixed_observations(shape: tuple[int, ...]) -> np.ndarray:
    # wide enough that some values are clipped at ±clip_obs
    return np.random.default_rng(1).normal(0.0, 5.0, (64, *shape)).astype(np.float32)


def test_statistics_round_trip_through_json_and_vec_normalize(tmp_path) -> None:
    trained = _trained_statistics()
    stats = from_vec_normalize(trained)
    assert stats.obs_count > 1
    assert (stats.gamma, stats.clip_obs) == (0.97, 3.0)
    path = save_normalization(tmp_path / "vecnormalize.json", trained)
    text = json.loads(path.read_text())
    assert "provenance" in text  # where the numbers come from
    loaded = load_normalization(path)
    np.testing.assert_array_equal(loaded.obs_mean, trained.obs_rms.mean)
    np.testing.assert_array_equal(loaded.obs_var, trained.obs_rms.var)
    assert loaded.as_data() == stats.as_data()  # every number, every bit
    obs = _fixed_observations(stats.shape)
    expected = trained.normalize_obs(obs)
    assert np.any(np.abs(expected) == 3.0)  # clipping is exercised
    np.testing.assert_array_equal(loaded.normalize_obs(obs), expected)
    # and into a fresh VecNormalize: the same normalised observations, frozen
    rebuilt = to_vec_normalize(loaded, _venv(seed=5))
    assert not rebuilt.training
    np.testing.assert_array_equal(rebuilt.normalize_obs(obs), expected)
    np.testing.assert_array_equal(
        rebuilt.normalize_reward(np.array([1.0, -2.0])),
        trained.normalize_reward(np.array([1.0, -2.0])),
    )
    assert from_vec_normalize(rebuilt).as_data() == stats.as_data()
    # a training one updates its statistics as it steps
    training = to_vec_normalize(loaded, _venv(seed=5), training=True)
    training.reset()
    training.step(np.zeros((2, 1), np.float32))
    assert from_vec_normalize(training).obs_count > stats.obs_count


def test_a_pickle_still_loads_with_a_warning_and_converts_to_the_same(tmp_path) -> None:
    trained = _trained_statistics()
    pickled = tmp_path / "vecnormalize.pkl"
    trained.save(str(pickled))
    with pytest.warns(PickleWarning, match="is a pickle"):
        stats = load_normalization(pickled)
    assert stats.as_data() == from_vec_normalize(trained).as_data()
    (written,) = convert([pickled])
    assert written == tmp_path / "vecnormalize.json"
    assert load_normalization(written).as_data() == stats.as_data()
    with pytest.raises(FileExistsError, match="--overwrite"):
        convert([pickled])


def test_malformed_statistics_are_refused_by_name(tmp_path) -> None:
    path = tmp_path / "vecnormalize.json"
    path.write_text(json.dumps({"obs_rms": {}}))
    with pytest.raises(ValueError, match="must hold VecNormalize statistics"):
        load_normalization(path)
    data = from_vec_normalize(_trained_statistics()).as_data()
    del data["epsilon"]
    path.write_text(json.dumps(data))
    with pytest.raises(ValueError, match="missing or malformed: 'epsilon'"):
        load_normalization(path)
    data = from_vec_normalize(_trained_statistics()).as_data()
    data["obs_rms"]["var"][0] = -1.0
    path.write_text(json.dumps(data))
    with pytest.raises(ValueError, match="obs_var must be non-negative"):
        load_normalization(path)
    (tmp_path / "stats.npy").write_bytes(b"")
    with pytest.raises(ValueError, match=r"must be a \.json"):
        load_normalization(tmp_path / "stats.npy")
    stats = load_normalization(
        save_normalization(tmp_path / "ok.json", _trained_statistics())
    )
    with pytest.raises(
        ValueError, match=r"venv must observe the statistics' shape \(9,\)"
    ):
        to_vec_normalize(stats, make_vec_env({"task": "approach"}, 1, 0))


def test_the_shipped_agents_have_no_pickled_statistics() -> None:
    assert not list(POLICIES.glob("**/*.pkl"))
    for folder in POLICIES.iterdir():
        for name in ("vecnormalize.json", "best_vecnormalize.json"):
            assert isinstance(load_normalization(folder / name), NormalizationStats)


@pytest.mark.parametrize("agent", sorted(json.loads(SHIPPED_ACTIONS.read_text())))
def test_a_shipped_agent_acts_as_it_did_with_its_pickle(agent) -> None:
    """The JSON statistics: the pickle's normalised observations, bit for bit, and its actions."""
    recorded = json.loads(SHIPPED_ACTIONS.read_text())[agent]
    with warnings.catch_warnings():
        warnings.simplefilter("error", PickleWarning)  # no pickle is read
        policy = SB3Policy.load(POLICIES / f"{agent}.zip")
    assert isinstance(policy.normalization, NormalizationStats)
    obs = np.asarray(recorded["observations"], dtype=np.float32)
    normalized = policy.normalization.normalize_obs(obs)
    np.testing.assert_array_equal(normalized, np.float32(recorded["normalized"]))
    actions, _ = policy.model.predict(normalized, deterministic=True)
    np.testing.assert_allclose(actions, recorded["actions"], rtol=0, atol=1e-6)


def test_an_older_run_with_pickled_statistics_loads_with_a_warning(tmp_path) -> None:
    """A run saved before the JSON statistics: its .pkl is read, and the user told."""
    import shutil

    shipped = POLICIES / "ppo-approach"
    for name in ("best_model.zip", "config.yaml"):
        shutil.copy(shipped / name, tmp_path / name)
    stats = load_normalization(shipped / "best_vecnormalize.json")
    to_vec_normalize(stats, _venv()).save(str(tmp_path / "best_vecnormalize.pkl"))
    with pytest.warns(PickleWarning, match="best_vecnormalize.pkl is a pickle"):
        policy = SB3Policy.load(tmp_path / "best_model.zip")
    obs = _fixed_observations(stats.shape)
    np.testing.assert_array_equal(
        policy.normalization.normalize_obs(obs), stats.normalize_obs(obs)
    )
    # the JSON, once beside it, is read instead: no pickle is loaded
    save_normalization(tmp_path / "best_vecnormalize.json", stats)
    with warnings.catch_warnings():
        warnings.simplefilter("error", PickleWarning)
        SB3Policy.load(tmp_path / "best_model.zip")
