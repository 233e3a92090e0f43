"""Error types of the R2R supervisor.

A small hierarchy so callers can catch by meaning; each subclasses the built-in it refines, so a
``ConfigError`` is also a ``ValueError`` for code that knows nothing of this module.
"""

from __future__ import annotations


class R2RError(Exception):
    """Base of every error raised on purpose by this project."""


class ConfigError(R2RError, ValueError):
    """Bad configuration or input: names the field, the value and the allowed range."""


class InterlockError(R2RError, RuntimeError):
    """A command refused because the line state or a safety interlock forbids it."""


class PlantIOError(R2RError, OSError):
    """Reading from or writing to a plant (simulator or hardware) failed."""


class ExperimentError(R2RError, RuntimeError):
    """An identification or training experiment produced data that cannot support its result."""


class ArtifactError(R2RError, ValueError):
    """A stored model or identification file is of the wrong version, shape or content."""


class SharedMemoryError(R2RError, OSError):
    """A shared-memory segment is missing, of the wrong layout or version, closed, full or stuck."""
