"""The package version: one definition, read by ``pyproject.toml`` and re-exported as ``sbgrasp.__version__``."""

__version__ = "0.1.0"
