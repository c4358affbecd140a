"""The README's Python snippets run as written, and do what their text says."""

import re
from pathlib import Path

import pytest

README = Path(__file__).parents[1] / "README.md"
BLOCKS = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.DOTALL)


def _check_doa_block(namespace, printed):
    """The domain-of-attraction section: the numbers its text and comments promise at K_od = 500."""
    level, observer = namespace["level"], namespace["observer"]
    assert level.level == pytest.approx(1.04, abs=0.005)
    assert level.radius == pytest.approx(0.59, abs=0.005)
    assert observer.radius == pytest.approx(211, abs=0.5)
    assert "ρ 1.04, ball 0.59, observer 211" in printed
    assert namespace["inside"] is True  # the margin fits inside the sampled ball
    analysis = namespace["analysis"]
    assert analysis.contains(analysis.equilibrium, 0.6) is False
    assert namespace["conditions"] is True


def _check_supervisor_block(namespace, printed):
    """The supervisor section: five funnels with measured evidence, verified, a grasp."""
    names = [f.name for f in namespace["funnels"]]
    assert names == ["preshape", "approach", "hold", "stabilize", "manipulate"]
    assert all(f.evidence["status"] == "measured" for f in namespace["funnels"])
    assert "sequential composition verified" in printed
    assert namespace["info"]["termination_reason"] == "success"


#: per block (found by a line it contains): what its text promises
CHECKS = {
    "analysis = approach_analysis(K_od=500.0)": _check_doa_block,
    "funnels = grasp_funnels(sensors=default_sensors())": _check_supervisor_block,
}


@pytest.mark.parametrize("index", range(len(BLOCKS)))
def test_readme_block_runs(index, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)  # the tour saves a file
    namespace = {}
    exec(compile(BLOCKS[index], f"README block {index}", "exec"), namespace)
    printed = capsys.readouterr().out
    assert printed.strip(), "a snippet pasted as a script prints what it computes"
    for marker, check in CHECKS.items():
        if marker in BLOCKS[index]:
            check(namespace, printed)


def test_readme_has_blocks():
    assert len(BLOCKS) >= 2
    for marker in CHECKS:  # every check finds its block
        assert any(marker in block for block in BLOCKS), marker
