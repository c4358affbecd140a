"""Every script in examples/ runs and writes what it says."""

import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLES = sorted((Path(__file__).parents[1] / "examples").glob("*.py"))
#: the examples that compose funnels and call ``verify()``
VERIFYING = [p for p in EXAMPLES if ".verify()" in p.read_text()]


def _run(script: Path, out: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, str(script), "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )


@pytest.mark.parametrize("script", EXAMPLES, ids=[p.stem for p in EXAMPLES])
def test_example_runs(script, tmp_path):
    done = _run(script, tmp_path)
    assert done.returncode == 0, done.stderr
    assert list(tmp_path.glob("*.png")), "each example writes a figure"
    for gif in tmp_path.glob("*.gif"):  # an animation plays at a viewing rate
        from PIL import Image

        assert Image.open(gif).info["duration"] >= 20, gif  # [ms] a frame
    if script in VERIFYING:
        # the composition holds: the script says so (and would exit 1 otherwise)
        assert "sequential composition verified" in done.stdout, done.stdout
        assert "NOT verified" not in done.stdout, done.stdout


def test_some_example_verifies():
    assert [p.stem for p in VERIFYING] == ["custom_controller", "custom_funnels"]
