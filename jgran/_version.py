"""The one place jgran's version is written (pyproject.toml reads it; files record it)."""

__version__ = "0.2.0"
