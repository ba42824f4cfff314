"""The README's Python examples run as written (against the session's toy runs)."""

import re
from pathlib import Path

import pytest

README = Path(__file__).parents[1] / "README.md"
BLOCKS = re.findall(r"```python\n(.*?)```", README.read_text(), re.DOTALL)


def test_the_readme_has_python_examples():
    assert len(BLOCKS) >= 2


@pytest.mark.parametrize("code", BLOCKS, ids=[f"block{i}" for i in range(len(BLOCKS))])
def test_each_python_example_runs(code, tmp_path, monkeypatch, toy_reproduce):
    # The paths the examples name: the quick dataset and a multi-task run.
    (tmp_path / "data").mkdir()
    (tmp_path / "data" / "quick").symlink_to(toy_reproduce / "data")
    (tmp_path / "runs").mkdir()
    (tmp_path / "runs" / "mtl").symlink_to(toy_reproduce / "runs" / "train-tree")
    monkeypatch.chdir(tmp_path)
    exec(compile(code, str(README), "exec"), {})
