"""One exception tree, rooted in TrinavError; leaves also inherit the standard type."""

from __future__ import annotations


class TrinavError(Exception):
    """Base of every error trinav raises on purpose."""


class ConfigError(TrinavError, ValueError):
    """A configuration that cannot run: the message names the file, the key and the fault."""


class DriverError(TrinavError, OSError):
    """An input or output lost its device (unplugged, closed, bus error); the owner reopens it."""


class StateError(TrinavError, RuntimeError):
    """The state database cannot be used (e.g. written by a newer trinav)."""
