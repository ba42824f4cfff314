"""robot-embed: robot structure and motion embeddings with tree message-passing GNNs."""

from importlib.metadata import PackageNotFoundError, version

from robot_embed.errors import InputError

try:
    __version__ = version("robot-embed")
except PackageNotFoundError:  # running from a source tree without installation
    __version__ = "0.0.0"

__all__ = ["InputError", "__version__"]
