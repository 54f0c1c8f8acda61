"""Project exceptions: each subclasses the builtin it means, so callers can catch either."""

from __future__ import annotations


class CropdusterError(Exception):
    """Base of every error raised on purpose by cropduster."""


class ConfigError(CropdusterError, ValueError):
    """A mission or configuration value is invalid; the message names the key path and value."""

    def __init__(self, key: str, value: object, reason: str) -> None:
        self.key = key
        self.value = value
        self.reason = reason
        super().__init__(f"{key} = {value!r}: {reason}")


class RenamedKeyError(ConfigError):
    """A mission key that was renamed: "control.start_t was renamed control.start_s (seconds)"."""

    def __init__(self, key: str, value: object, new_key: str, unit: str) -> None:
        super().__init__(key, value, f"was renamed {new_key} ({unit})")
        self.new_key = new_key
        self.args = (f"{key} was renamed {new_key} ({unit})",)


class SafetyError(CropdusterError, ValueError):
    """A command would break a safety rule (geofence, no-spray zone, tank, link)."""


class LinkError(CropdusterError, RuntimeError):
    """A vehicle link failed or a vehicle refused a command."""


class ResultError(CropdusterError, ArithmeticError):
    """A computed result is not finite or beyond any meaningful magnitude: an error, not a figure."""
