"""Result files: atomic, with provenance; evaluations kept as they run, resumed, never replaced unasked."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from funnelgrasp.experiments.evaluate import (
    EPISODES_FILE,
    REPORT_FILE,
    EvaluateConfig,
    run_evaluate,
)
from funnelgrasp.results import (
    EpisodeLog,
    Interrupted,
    check_writable,
    prepare_output,
    provenance,
    replacing,
    write_json,
)

REPO = Path(__file__).parents[1]
#: a short evaluation: the approach task's episodes end at the touch
SHORT = EvaluateConfig(task="approach", episodes=3, seed=5)


def test_provenance_names_the_code_the_versions_the_command_and_the_machine():
    record = provenance()
    assert record["funnelgrasp"]
    assert record["python"].count(".") == 2
    assert {"numpy", "scipy", "gymnasium"} <= set(record["dependencies"])
    assert record["command"]
    assert record["time"].endswith("+00:00")
    assert record["machine"]["cpus"] >= 1
    if (REPO / ".git").exists():  # a checkout (CI clones one): its commit
        commit = subprocess.run(
            ["git", "-C", str(REPO), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
        assert record["git"]["commit"] == commit


def test_a_failed_write_leaves_the_old_file_whole_and_no_temporary(tmp_path):
    path = write_json(tmp_path / "r.json", {"value": 1.0})
    before = path.read_text()
    with pytest.raises(ValueError, match="JSON compliant"):  # JSON has no NaN
        write_json(path, {"value": float("nan")})
    assert path.read_text() == before
    assert json.loads(before)["provenance"]["funnelgrasp"]

    def half_a_figure() -> None:
        with replacing(tmp_path / "f.png") as temporary:
            temporary.write_bytes(b"half a figure")
            raise RuntimeError("the plot failed")

    with pytest.raises(RuntimeError, match="plot failed"):
        half_a_figure()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.json"]


def test_an_output_folder_is_checked_before_the_work(tmp_path):
    (tmp_path / "file").write_text("")
    with pytest.raises(FileExistsError, match="must be a folder"):
        check_writable(tmp_path / "file" / "out")
    with pytest.raises(PermissionError, match="can be written"):
        prepare_output("/proc/funnelgrasp-results")  # not writable, even for root
    out = prepare_output(tmp_path / "run", ["a.json"])
    (out / "a.json").write_text("{}")
    with pytest.raises(FileExistsError, match=r"--resume.*--overwrite"):
        prepare_output(out, ["a.json"])
    assert (out / "a.json").exists()  # refused: nothing removed
    prepare_output(out, ["a.json"], overwrite=True)
    assert not (out / "a.json").exists()
    with pytest.raises(ValueError, match="exclude each other"):
        prepare_output(out, ["a.json"], overwrite=True, resume=True)


def test_an_episode_log_drops_a_cut_line_and_refuses_another_configuration(tmp_path):
    path = tmp_path / "episodes.jsonl"
    with EpisodeLog(path, {"seed": 0}, resume=False) as log:
        log.append({"seed": 0})
        log.append({"seed": 1})
    with path.open("a") as file:
        file.write('{"seed": 2, "succ')  # killed mid-write
    with EpisodeLog(path, {"seed": 0}, resume=True) as log:
        assert log.episodes == [{"seed": 0}, {"seed": 1}]
        log.append({"seed": 2})
    assert [json.loads(line) for line in path.read_text().splitlines()[1:]] == [
        {"seed": 0},
        {"seed": 1},
        {"seed": 2},
    ]
    with pytest.raises(ValueError, match="differs in seed"):
        EpisodeLog(path, {"seed": 7}, resume=True)


def test_an_interrupted_evaluation_keeps_its_episodes_and_resumes_to_the_same_report(
    tmp_path,
):
    whole = run_evaluate(SHORT, tmp_path / "whole")
    cut = tmp_path / "cut" / EPISODES_FILE
    # Ctrl-C once an episode is kept (the three run at once, batched: the
    # question comes as they run, and the ones that ended stay)
    with pytest.raises(Interrupted, match=r"of 3 episodes kept.*--resume") as error:
        run_evaluate(SHORT, tmp_path / "cut", stop=lambda: _lines(cut) >= 1 + 1)
    kept = _lines(cut) - 1
    assert 1 <= kept < 3
    assert f"{kept} of 3 episodes kept" in str(error.value)
    assert not (tmp_path / "cut" / REPORT_FILE).exists()
    with pytest.raises(FileExistsError, match="--resume"):
        run_evaluate(SHORT, tmp_path / "cut")
    resumed = run_evaluate(SHORT, tmp_path / "cut", resume=True)
    assert resumed["resumed_episodes"] == kept
    assert resumed["per_episode"] == whole["per_episode"]
    assert resumed["success_rate"] == whole["success_rate"]
    other = EvaluateConfig(task="approach", episodes=3, seed=6)
    with pytest.raises(ValueError, match="differs in seed"):
        run_evaluate(other, tmp_path / "cut", resume=True)


def _until(condition, timeout: float = 120.0) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, "timed out waiting"
        time.sleep(0.2)


def _lines(path: Path) -> int:
    return len(path.read_text().splitlines()) if path.exists() else 0


@contextlib.contextmanager
def _interruptible(argv: list[str]) -> Iterator[subprocess.Popen]:
    """The command in a session of its own, Ctrl-C as a terminal's; ended if the test fails.

    SIGINT goes to its whole group, as a terminal's Ctrl-C does. The child gets
    the default handler back: started from a shell that ignores SIGINT (the
    suite as a background job), it would inherit SIG_IGN, and Python keeps it.
    """
    run = subprocess.Popen(
        argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        start_new_session=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )  # fmt: skip
    try:
        yield run
    finally:
        if run.poll() is None:  # a failed test leaves no command and no workers
            with contextlib.suppress(ProcessLookupError):
                os.killpg(run.pid, signal.SIGKILL)
            run.wait(timeout=30)


def test_ctrl_c_on_the_command_is_one_line_exit_130_and_keeps_the_episodes(tmp_path):
    out = tmp_path / "run"
    # many episodes: batched, forty would all end before the signal could come
    argv = [
        sys.executable, "-m", "funnelgrasp.cli", "evaluate", "--task", "approach",
        "--episodes", "4000", "--out", str(out), "--no-progress",
    ]  # fmt: skip
    with _interruptible(argv) as run:
        _until(lambda: _lines(out / EPISODES_FILE) >= 1 + 2)
        os.killpg(run.pid, signal.SIGINT)
        _stdout, stderr = run.communicate(timeout=120)
    assert run.returncode == 130, stderr
    kept = _lines(out / EPISODES_FILE) - 1
    assert stderr.strip().count("\n") == 0, stderr  # one line, no traceback
    assert f"{kept} of 4000 episodes kept" in stderr
    assert "--resume" in stderr
    assert not (out / REPORT_FILE).exists()
    finish = [*argv[:7], "5", *argv[8:], "--resume"]  # fewer: only the summary
    done = subprocess.run(finish, capture_output=True, text=True, check=False)
    assert done.returncode == 0, done.stderr
    report = json.loads((out / REPORT_FILE).read_text())
    assert [e["seed"] for e in report["per_episode"]] == [0, 1, 2, 3, 4]
    assert report["provenance"]["command"][-1] == "--resume"


def test_ctrl_c_on_a_comparison_stops_its_workers_and_resume_finishes_it(tmp_path):
    out = tmp_path / "compare"
    # enough episodes that the cells cannot all end before the signal comes
    argv = [
        sys.executable, "-m", "funnelgrasp.cli", "compare", "--task", "approach",
        "--episodes", "200", "--conditions", "default", "--jobs", "2",
        "--out", str(out), "--no-progress",
    ]  # fmt: skip
    logs = lambda: list(out.glob(f"default/*/{EPISODES_FILE}"))  # noqa: E731
    with _interruptible(argv) as run:
        _until(lambda: sum(_lines(p) - 1 for p in logs()) >= 2)
        os.killpg(run.pid, signal.SIGINT)
        _, stderr = run.communicate(timeout=120)
    assert run.returncode == 130, stderr
    assert stderr.strip().count("\n") == 0, stderr
    assert "episodes kept" in stderr
    kept = {p.parent.name: _lines(p) - 1 for p in logs()}
    assert sum(kept.values()) >= 2
    assert not (out / "compare.json").exists()
    done = subprocess.run(
        [*argv, "--resume"], capture_output=True, text=True, check=False
    )
    assert done.returncode == 0, done.stderr
    for name, count in kept.items():  # the kept episodes were not run again
        report = json.loads((out / "default" / name / REPORT_FILE).read_text())
        assert report["resumed_episodes"] == count
        assert [e["seed"] for e in report["per_episode"]] == list(range(200))
    assert json.loads((out / "compare.json").read_text())["table"]["default"]


def test_a_result_file_gets_the_mode_the_umask_gives(tmp_path):
    """Not the temporary file's private 0600: a results folder shared with a
    group stays readable to it."""
    mask = os.umask(0o002)
    try:
        written = write_json(tmp_path / "report.json", {"a": 1})
        with replacing(tmp_path / "figure.png") as temporary:
            temporary.write_bytes(b"png")
    finally:
        os.umask(mask)
    for path in (written, tmp_path / "figure.png"):
        assert path.stat().st_mode & 0o777 == 0o664, path
