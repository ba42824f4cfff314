"""robot-embed: robot structure and motion embeddings with tree message-passing GNNs."""

from importlib.metadata import PackageNotFoundError, version

from robot_embed.errors import InputError

try:
    __version__ = version("robot-embed")
except PackageNotFoundError:  # running from a source tree without installation
    __version__ = "0.0.0"

__all__ = ["InputError", "__version__", "load_run", "morphology"]


def __getattr__(name: str) -> object:
    """``robot_embed.load_run`` and ``robot_embed.morphology`` without importing torch for
    ``robot-embed --help``."""
    if name == "load_run":
        from robot_embed.runs import load_run

        return load_run
    if name == "morphology":
        from robot_embed.morphology import morphology

        return morphology
    raise AttributeError(f"module 'robot_embed' has no attribute {name!r}")
