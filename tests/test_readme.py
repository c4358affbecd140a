"""The README's Python snippets run as written."""

import re
from pathlib import Path

import pytest

README = Path(__file__).parents[1] / "README.md"
BLOCKS = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.DOTALL)


@pytest.mark.parametrize("index", range(len(BLOCKS)))
def test_readme_block_runs(index, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # the tour saves a file
    exec(compile(BLOCKS[index], f"README block {index}", "exec"), {})


def test_readme_has_blocks():
    assert len(BLOCKS) >= 2
