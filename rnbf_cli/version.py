"""The package's version, on its own so that every layer can record it in what it writes."""

__version__ = "0.1.0"  # as pyproject.toml's
