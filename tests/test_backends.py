"""Backends: the same results here, on a local process pool and on a local Ray of 2 CPUs.

Ray starts once for the module (it costs seconds); without the ray extra
those tests are skipped.
"""

import json
import os
import signal
import sys

import pytest

from funnelgrasp.backends import (
    RAY_EXTRA,
    LocalBackend,
    Work,
    chunks,
    make_backend,
    run_in_order,
)
from funnelgrasp.cli import main
from funnelgrasp.experiments.compare import CompareConfig, run_compare
from funnelgrasp.experiments.doa import DoaConfig, run_doa
from funnelgrasp.experiments.evaluate import (
    EPISODES_FILE,
    REPORT_FILE,
    EvaluateConfig,
    run_evaluate,
)
from funnelgrasp.results import Interrupted

SHORT = EvaluateConfig(task="approach", episodes=4, seed=11)


@pytest.fixture(scope="module")
def ray_backend():
    ray = pytest.importorskip("ray")
    from funnelgrasp.backends import RayBackend

    ray.init(num_cpus=2, include_dashboard=False, logging_level="WARNING")
    backend = RayBackend()  # joins the Ray started here
    assert backend.workers == 2
    yield backend
    backend.close()  # not the one it started: Ray goes on until shutdown
    assert ray.is_initialized()
    ray.shutdown()


@pytest.fixture(scope="module")
def local_report(tmp_path_factory):
    return run_evaluate(SHORT, tmp_path_factory.mktemp("local") / "e")


def _square(x: int) -> int:
    return x * x


def test_local_backends_hand_back_every_result_in_order():
    work = [Work(_square, (k,)) for k in range(5)]
    assert run_in_order(LocalBackend(), work) == [0, 1, 4, 9, 16]
    seen = []
    assert run_in_order(LocalBackend(2), work, lambda i, r: seen.append(i)) == [
        0,
        1,
        4,
        9,
        16,
    ]
    assert sorted(seen) == list(range(5))
    assert chunks(list(range(5)), LocalBackend(2)) == [[0], [1], [2], [3], [4]]
    # batched work: at least one piece per worker, or (not spread) whole batches
    assert chunks(list(range(5)), LocalBackend(2), batch=4) == [[0, 1, 2], [3, 4]]
    assert chunks(list(range(5)), LocalBackend(2), batch=4, spread=False) == [
        [0, 1, 2, 3],
        [4],
    ]


def test_a_bad_backend_or_address_is_refused():
    with pytest.raises(ValueError, match="backend must be one of"):
        make_backend("dask")
    with pytest.raises(ValueError, match=r"--address .* needs --backend ray"):
        make_backend("local", address="auto")
    with pytest.raises(ValueError, match="jobs must be at least 1"):
        LocalBackend(0)


def test_the_command_refuses_address_without_ray_and_ray_without_the_extra(
    tmp_path, capsys, monkeypatch
):
    argv = ["evaluate", "--episodes", "1", "--out", str(tmp_path / "e")]
    with pytest.raises(SystemExit) as stopped:
        main([*argv, "--address", "auto"])
    assert stopped.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert "--address" in err
    assert "--backend ray" in err
    monkeypatch.setitem(sys.modules, "ray", None)  # as if not installed
    with pytest.raises(SystemExit) as stopped:
        main([*argv, "--backend", "ray"])
    assert stopped.value.code == 2
    assert capsys.readouterr().err.strip().endswith(RAY_EXTRA)
    assert not (tmp_path / "e").exists()


def test_a_local_pool_gives_the_in_process_episodes(tmp_path, local_report):
    pooled = run_evaluate(SHORT, tmp_path / "pool", backend=LocalBackend(2))
    assert pooled["per_episode"] == local_report["per_episode"]
    assert pooled["backend"] == {"name": "local", "workers": 2}


def test_evaluate_on_ray_gives_the_same_episodes_and_log(
    tmp_path, tmp_path_factory, ray_backend, local_report
):
    report = run_evaluate(SHORT, tmp_path / "ray", backend=ray_backend)
    assert report["per_episode"] == local_report["per_episode"]
    assert report["success_rate"] == local_report["success_rate"]
    assert report["backend"]["name"] == "ray"
    lines = (tmp_path / "ray" / EPISODES_FILE).read_text().splitlines()
    assert [json.loads(line)["seed"] for line in lines[1:]] == [11, 12, 13, 14]
    with pytest.raises(ValueError, match="policy must be None"):
        run_evaluate(SHORT, tmp_path / "other", policy=object(), backend=ray_backend)


def test_an_interrupted_evaluation_on_ray_resumes_here_to_the_same_report(
    tmp_path, ray_backend, local_report
):
    config = EvaluateConfig(task="approach", episodes=4, seed=11)
    ended = []
    with pytest.raises(Interrupted, match=r"of 4 episodes kept.*--resume"):
        run_evaluate(
            config,
            tmp_path / "cut",
            progress=ended.append,
            stop=lambda: bool(ended),  # after the first piece ends
            backend=ray_backend,
        )
    kept = len((tmp_path / "cut" / EPISODES_FILE).read_text().splitlines()) - 1
    assert 1 <= kept < 4
    assert not (tmp_path / "cut" / REPORT_FILE).exists()
    # another backend resumes it: the backend is not part of the configuration
    resumed = run_evaluate(config, tmp_path / "cut", resume=True)
    assert resumed["resumed_episodes"] == kept
    assert resumed["per_episode"] == local_report["per_episode"]


def test_a_lost_worker_is_retried_and_the_results_complete(tmp_path, ray_backend):
    marker = tmp_path / "died-once"

    def dies_once(x: int) -> int:  # pickled by value: a local function
        if x == 1 and not marker.exists():
            marker.write_text(str(os.getpid()))
            os.kill(os.getpid(), signal.SIGKILL)  # the worker is lost mid-task
        return x * x

    work = [Work(dies_once, (k,)) for k in range(4)]
    assert run_in_order(ray_backend, work) == [0, 1, 4, 9]
    assert marker.exists()


def test_an_error_of_the_work_is_raised_as_itself(ray_backend):
    def refuses(x: int) -> int:
        raise ValueError(f"x must be even, got {x}")

    with pytest.raises(ValueError, match="x must be even, got 3"):
        run_in_order(ray_backend, [Work(refuses, (3,))])


def test_compare_on_ray_gives_the_same_table(tmp_path, ray_backend, mplcleanup):
    config = CompareConfig(
        task="approach", episodes=1, seed=3, conditions=("default",), jobs=1
    )
    here = run_compare(config, tmp_path / "here")
    there = run_compare(config, tmp_path / "ray", backend=ray_backend)
    assert there["table"] == here["table"]
    assert there["backend"]["name"] == "ray"
    for folder in (tmp_path / "ray" / "default").iterdir():
        mine = json.loads((folder / REPORT_FILE).read_text())
        theirs = json.loads(
            (tmp_path / "here" / "default" / folder.name / REPORT_FILE).read_text()
        )
        assert mine["per_episode"] == theirs["per_episode"]


def test_doa_on_ray_gives_the_same_sweep(tmp_path, ray_backend, mplcleanup):
    config = DoaConfig(
        kod=(100.0, 1000.0), samples=2, seed=2, slice_points=3, lyapunov_samples=50,
        horizon=1.0, bisections=1,
    )  # fmt: skip
    here = run_doa(config, tmp_path / "here")
    there = run_doa(config, tmp_path / "ray", backend=ray_backend)
    for key in ("sweep", "slice", "scaling", "loop"):
        assert there[key] == here[key], key


def test_a_training_sweep_writes_the_runs_train_writes(tmp_path):
    pytest.importorskip("stable_baselines3")
    import yaml

    from funnelgrasp.rl import TrainConfig, train

    budget = ["--timesteps", "512", "--n-envs", "4", "--eval-freq", "512"]
    argv = ["train", "--algo", "ppo", "--task", "approach", "--seeds", "5", *budget]
    argv += ["--eval-episodes", "1", "--no-progress", "--out", str(tmp_path / "sweep")]
    assert main(argv) == 0
    single = TrainConfig(
        "ppo", "approach", timesteps=512, seed=5, n_envs=4, eval_freq=512,
        eval_episodes=1, progress=False,
    )  # fmt: skip
    alone = train(single, tmp_path / "alone")
    run = tmp_path / "sweep" / "ppo-approach-seed5"
    curve = json.loads((run / "learning_curve.json").read_text())
    assert curve["mean_return"] == alone["mean_return"]
    assert yaml.safe_load((run / "config.yaml").read_text()) == yaml.safe_load(
        (tmp_path / "alone" / "config.yaml").read_text()
    )
    mtime = (run / "model.zip").stat().st_mtime_ns
    assert main([*argv, "--resume"]) == 0  # a finished run is kept as it is
    assert (run / "model.zip").stat().st_mtime_ns == mtime


def test_a_training_sweep_on_ray_trains_the_same_agents(tmp_path, ray_backend):
    pytest.importorskip("stable_baselines3")
    from funnelgrasp.rl import TrainConfig, train
    from funnelgrasp.rl.train import train_sweep

    runs = [
        TrainConfig(
            algo,
            "approach",
            timesteps=512,
            seed=5,
            n_envs=4,
            eval_freq=512,
            eval_episodes=1,
            progress=False,
        )
        for algo in ("ppo", "sac")
    ]
    records = train_sweep(runs, tmp_path / "sweep", backend=ray_backend)
    assert list(records) == ["ppo-approach-seed5", "sac-approach-seed5"]
    alone = train(runs[1], tmp_path / "alone")
    assert records["sac-approach-seed5"]["mean_return"] == alone["mean_return"]
    assert (tmp_path / "sweep" / "ppo-approach-seed5" / "model.zip").is_file()
