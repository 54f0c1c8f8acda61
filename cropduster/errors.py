"""Project exceptions: each subclasses the builtin it means, so callers can catch either."""

from __future__ import annotations


class CropdusterError(Exception):
    """Base of every error raised on purpose by cropduster."""


class ConfigError(CropdusterError, ValueError):
    """An input value is invalid: a mission key, a library parameter, a field of a sensor reading.

    The one (key, value, reason) error family: `key` is the key path as the raiser knows it
    ("model.alpha" from a mission, "alpha" from a FieldModel argument, "reading.t"), and the
    message is one line, "key = value: reason"."""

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
