"""The README's and the docs' Python examples run as written (against the session's toy
runs)."""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).parents[1]
README = ROOT / "README.md"
PAGES = [README, *sorted((ROOT / "docs").rglob("*.md"))]
BLOCKS = [
    (page, code)
    for page in PAGES
    for code in re.findall(r"```python\n(.*?)```", page.read_text(), re.DOTALL)
]


def test_the_readme_and_the_docs_have_python_examples():
    assert {page.name for page, _ in BLOCKS} >= {"README.md", "python.md"}


@pytest.mark.parametrize(
    ("page", "code"),
    BLOCKS,
    ids=[f"{page.relative_to(ROOT)}-{i}" for i, (page, _) in enumerate(BLOCKS)],
)
def test_each_python_example_runs(page, code, tmp_path, monkeypatch, toy_reproduce):
    # The paths the examples name: the quick dataset and a multi-task run.
    (tmp_path / "data").mkdir()
    (tmp_path / "data" / "quick").symlink_to(toy_reproduce / "data")
    (tmp_path / "runs").mkdir()
    (tmp_path / "runs" / "mtl").symlink_to(toy_reproduce / "runs" / "train-tree")
    monkeypatch.chdir(tmp_path)
    exec(compile(code, str(page), "exec"), {})
