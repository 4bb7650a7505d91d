"""The one exception tree of gaitcast.

Every error the project raises on purpose derives from :class:`GaitcastError`; each
leaf also inherits the matching builtin so callers that only know the builtin still
catch it. The CLI turns these into a one-line message and an exit code, never a
traceback.

One exit code per kind of error, in every command (README, "Exit codes"; the
``sysexits.h`` names): 65 a bad input data file (:class:`DataError`), 69 a device
or port unavailable (:class:`DeviceError`, :class:`UnavailableError`), 78 a bad
option, configuration or model file (:class:`ConfigError`, :class:`ModelError`),
2 a command line the parser refuses, 130 interrupted, 1 anything else. A model file
counts as configuration, not as input data: it is what ``--model`` or
``model.path`` chose, and for the systemd unit a restart cannot mend it (the unit
does not restart on 78). Code that catches an error to add context keeps its exit
code (the daemon re-raises a :class:`ModelError` as a :class:`ConfigError` naming
``model.path``: both 78); it never turns a data file's error into an option's.
"""

from __future__ import annotations

import errno


class GaitcastError(Exception):
    """Root of every error gaitcast raises on purpose (exit 1 unless a subclass says
    otherwise)."""

    exit_code: int = 1


class ConfigError(GaitcastError, ValueError):
    """A configuration value, option or file is invalid, or a path they name cannot
    be used (exit 78, EX_CONFIG).

    Several mistakes found at once (:func:`gaitcast.daemon.config.load_config`) are
    one error of one line per mistake.
    """

    exit_code = 78


class DataError(GaitcastError, ValueError):
    """An input data file (BVH, IMU file, joint map, recording) is missing,
    unreadable or malformed, or holds nothing to work on (exit 65, EX_DATAERR)."""

    exit_code = 65


class BVHError(DataError):
    """A BVH file is malformed; the message names the file and the line (exit 65).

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
    """A skeleton's joints cannot be mapped to the body parts gaitcast needs, or a
    joint map file is bad (exit 65)."""


class ModelError(GaitcastError, ValueError):
    """A model file is missing, corrupt, or of an unsupported version, or cannot do
    what was asked of it (exit 78, EX_CONFIG: a model is configuration; see the
    module's docstring)."""

    exit_code = 78


class DeviceError(GaitcastError, OSError):
    """The sensor device is missing, vanished, or does not speak the protocol (exit 69)."""

    exit_code = 69


class UnavailableError(GaitcastError, OSError):
    """Something the daemon needs is busy right now (its port is in use): a later
    retry may work (exit 69, EX_UNAVAILABLE, which the unit restarts on)."""

    exit_code = 69


class ProtocolError(GaitcastError, ValueError):
    """Bytes or messages that violate a wire or serial protocol (exit 1: the
    driver and the clients count and skip these; one that reaches the command line
    is none of the kinds above)."""


class ChildError(GaitcastError):
    """A ``gaitcast`` child process (the demo's emulator, daemon or viewer) failed;
    the exit code is the child's own when it is one of the table's, so a bad BVH
    is 65 from ``gaitcast demo --bvh`` as from ``gaitcast emulate --bvh``.

    Parameters
    ----------
    message : str
    exit_code : int
        The child's exit code (1 when it died of a signal or of a bug).
    """

    def __init__(self, message: str, exit_code: int = 1) -> None:
        super().__init__(message)
        self.exit_code = exit_code if exit_code > 1 else 1


# A socket's address busy, or its interface not up yet (at boot): worth a retry.
_RETRYABLE_BIND = (errno.EADDRINUSE, errno.EADDRNOTAVAIL, errno.ENODEV)


def bind_error(what: str, error: OSError) -> GaitcastError:
    """The error to raise for a socket that cannot bind (``error`` carries an errno,
    as ``zmq.ZMQError`` does): :class:`UnavailableError` (exit 69, restarted) when
    the address is busy or not there yet, :class:`ConfigError` (exit 78) otherwise."""
    if getattr(error, "errno", None) in _RETRYABLE_BIND:
        return UnavailableError(f"{what}: {error} (busy, or the network not up yet?)")
    return ConfigError(f"{what}: {error}")
