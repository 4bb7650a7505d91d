"""The one exception tree of gaitcast.

Every error the project raises on purpose derives from :class:`GaitcastError`; each
leaf also inherits the matching builtin so callers that only know the builtin still
catch it. The CLI turns these into a one-line message and an exit code, never a
traceback.
"""

from __future__ import annotations

import errno


class GaitcastError(Exception):
    """Root of every error gaitcast raises on purpose."""

    exit_code: int = 1


class ConfigError(GaitcastError, ValueError):
    """A configuration value, option or file is invalid (exit 78, EX_CONFIG)."""

    exit_code = 78


class DataError(GaitcastError, ValueError):
    """An input data file (BVH, IMU stream, joint map) is malformed (exit 65, EX_DATAERR)."""

    exit_code = 65


class BVHError(DataError):
    """A BVH file is malformed; the message names the file and the line.

    Parameters
    ----------
    source : str
        File path (or ``"<string>"``).
    line : int or None
        1-based line number where the problem was found, if known.
    problem : str
        What is wrong.
    """

    def __init__(self, source: str, line: int | None, problem: str) -> None:
        self.source = source
        self.line = line
        self.problem = problem
        where = f"{source}:{line}" if line is not None else source
        super().__init__(f"{where}: {problem}")


class JointMapError(DataError):
    """A skeleton's joints cannot be mapped to the body parts gaitcast needs."""


class ModelError(GaitcastError, ValueError):
    """A model file is missing, corrupt, or of an unsupported version."""


class DeviceError(GaitcastError, OSError):
    """The sensor device is missing, vanished, or does not speak the protocol (exit 69)."""

    exit_code = 69


class UnavailableError(GaitcastError, OSError):
    """Something the daemon needs is busy right now (its port is in use): a later
    retry may work (exit 69, EX_UNAVAILABLE, which the unit restarts on)."""

    exit_code = 69


class ProtocolError(GaitcastError, ValueError):
    """Bytes or messages that violate a wire or serial protocol."""


# A socket's address busy, or its interface not up yet (at boot): worth a retry.
_RETRYABLE_BIND = (errno.EADDRINUSE, errno.EADDRNOTAVAIL, errno.ENODEV)


def bind_error(what: str, error: OSError) -> GaitcastError:
    """The error to raise for a socket that cannot bind (``error`` carries an errno,
    as ``zmq.ZMQError`` does): :class:`UnavailableError` (exit 69, restarted) when
    the address is busy or not there yet, :class:`ConfigError` (exit 78) otherwise."""
    if getattr(error, "errno", None) in _RETRYABLE_BIND:
        return UnavailableError(f"{what}: {error} (busy, or the network not up yet?)")
    return ConfigError(f"{what}: {error}")
