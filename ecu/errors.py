"""The exception tree of ecu-dob.

Exceptions are for the edges only: loading configuration, building models, parsing
command lines. Inside the control loop nothing raises; bad data become health records.
"""

from __future__ import annotations


class EcuDobError(Exception):
    """Root of every error this project raises on purpose."""


class ConfigError(EcuDobError):
    """Configuration that cannot be used: unknown key, bad value, inconsistent model.

    The message names the offending key; the command line prints it on one line and
    exits with status 2.
    """


class ModelError(ConfigError):
    """A model that the theory refuses, e.g. a non-minimum-phase nominal plant."""


class FilterDesignError(ConfigError):
    """A filter that cannot be realised: unstable, improper or degenerate."""


def one_line(exc: BaseException, limit: int = 300) -> str:
    """An exception's message on one line (its type's name when it has none), at most
    ``limit`` characters: what an error of a library becomes inside one of ours."""
    return " ".join((str(exc).strip() or type(exc).__name__).split())[:limit]
