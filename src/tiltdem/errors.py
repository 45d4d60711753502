"""Errors that tiltdem raises on purpose, each with a message meant for a person."""

from __future__ import annotations


class TiltdemError(Exception):
    """Base class of tiltdem's own errors."""


class ConfigError(TiltdemError, ValueError):
    """A parameter is out of its allowed range; the message names it and the range."""

    def __init__(self, parameter: str, message: str):
        super().__init__(f"{parameter}: {message}")
        self.parameter = parameter
        self.message = message

    def __reduce__(self):  # rebuilt whole in another process (a spawned worker's error)
        return (type(self), (self.parameter, self.message))


class NumericalInstability(TiltdemError, RuntimeError):
    """The integration blew up (a sphere too fast or not finite)."""

    def __init__(self, message: str, sphere: int = -1, step: int = -1):
        super().__init__(message)
        self.sphere = sphere
        self.step = step

    def __reduce__(self):
        return (type(self), (str(self), self.sphere, self.step))
