"""The configuration is torch-free and the robot layer reads no other layer's settings."""

import ast
import subprocess
import sys
from pathlib import Path

import robot_embed

PACKAGE = Path(robot_embed.__file__).parent


def test_configs_presets_and_the_cli_import_without_torch():
    code = (
        "import sys, robot_embed.config, robot_embed.reproduce, robot_embed.cli.config\n"
        "heavy = ('torch', 'robot_embed.reproduce.pipeline')\n"
        "print(sorted(m for m in heavy if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def _imports(path: Path) -> set[str]:
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module)
        elif isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
    return names


def test_the_robot_layer_imports_only_its_own_config():
    for path in (PACKAGE / "robots").glob("*.py"):
        configs = {m for m in _imports(path) if m.startswith("robot_embed.config")}
        assert configs <= {"robot_embed.config.robots", "robot_embed.config.spec"}, path.name
    for path in (PACKAGE / "config").glob("*.py"):  # and no config imports a layer above it
        above = {m for m in _imports(path) if m.startswith("robot_embed.")}
        allowed = {"robot_embed.errors"} | {m for m in above if m.startswith("robot_embed.config")}
        assert above <= allowed, path.name
