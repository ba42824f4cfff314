"""The docs site builds strictly, names every command, and the README stays a front page."""

import re
import subprocess
import sys
from pathlib import Path

from robot_embed.cli import cli

ROOT = Path(__file__).parents[1]


def test_the_docs_site_builds_strictly(tmp_path):
    """A broken link, a page missing from the nav or an API reference to nothing fails."""
    result = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(tmp_path)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
        env={"NO_MKDOCS_2_WARNING": "1", "PATH": "/usr/bin:/bin"},
    )
    assert result.returncode == 0, result.stderr[-3000:]
    page = (tmp_path / "commands" / "inspect" / "index.html").read_text()
    assert "--graph" in page  # generated from the parser, not written by hand
    assert "qpos_from_joint_positions" in (tmp_path / "api" / "index.html").read_text()


def test_every_command_has_its_page_in_the_nav():
    nav = (ROOT / "mkdocs.yml").read_text()
    for name in cli.commands:
        assert (ROOT / "docs" / "commands" / f"{name}.md").is_file(), name
        assert f"commands/{name}.md" in nav, name


def test_the_readme_is_a_front_page_whose_links_resolve():
    text = (ROOT / "README.md").read_text()
    assert len(text.splitlines()) <= 200
    assert not re.search(r"/tmp/|\(#\d+|the release before", text)  # no lab notebook
    links = re.findall(r"\]\(([^)#]+)\)", text)
    assert links and all((ROOT / link).exists() for link in links if "://" not in link)
