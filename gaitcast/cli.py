"""The ``gaitcast`` command: one entry point, one sub-command per job.

Sub-commands are imported only when run, so ``gaitcast tap`` (later) does not pay
for numba. Each sub-command module has ``main(argv=None) -> int``. Only this module
configures logging; errors derived from :class:`GaitcastError` become one line on
stderr per problem and the error's exit code (one per kind of error, the same in
every command: README, "Exit codes"; :mod:`gaitcast.errors`), never a traceback.
"""

from __future__ import annotations

import importlib
import logging
import os
import sys

from gaitcast import __version__
from gaitcast.errors import GaitcastError

# name -> (module, one-line help). Only commands that exist are listed.
COMMANDS: dict[str, tuple[str, str]] = {
    "synth-imu": ("gaitcast.models.sensor.cmd_synth_imu", "synthesise the shin IMU of a BVH take (file, 30 Hz features, plot)"),
    "train": ("gaitcast.models.learning.cmd_train", "train a model file from BVH takes"),
    "segment": ("gaitcast.models.learning.cmd_segment", "gait cycles and phases of BVH takes (stats, a plot)"),
    "evaluate": ("gaitcast.models.evaluation.cmd_evaluate", "score a model on held-out BVH takes against baselines"),
    "info": ("gaitcast.models.learning.cmd_info", "what a model file is: body, licence and credits, training data"),
    "bench": ("gaitcast.models.runtime.cmd_bench", "per-frame inference latency by model size, warm-up, memory"),
    "imu": ("gaitcast.daemon.cmd_imu", "read a 3-Space sensor: live 30 Hz IMU features and driver counters"),
    "emulate": ("gaitcast.daemon.cmd_emulate", "emulate a 3-Space sensor on a pty or TCP port, with fault injection"),
    "run": ("gaitcast.daemon.cmd_run", "the daemon: sensor -> 30 Hz poses -> ZeroMQ (wire protocol v1)"),
    "tap": ("gaitcast.clients.cmd_tap", "subscribe to daemons and print their frames (live table or JSON lines)"),
    "record": ("gaitcast.clients.cmd_record", "record a daemon's pose stream to a BVH file"),
    "view": ("gaitcast.clients.cmd_view", "draw the live skeleton in a browser (page on 127.0.0.1)"),
    "demo": ("gaitcast.cmd_demo", "emulator -> daemon -> viewer on the bundled model and take"),
    "replay": ("gaitcast.daemon.cmd_replay", "feed a recording of raw sensor samples through the pipeline again"),
    "broker": ("gaitcast.clients.cmd_broker", "one address for every daemon: a ZeroMQ XSUB/XPUB proxy"),
    "vmc": ("gaitcast.clients.cmd_vmc", "daemons' poses as VMC (OSC over UDP) for Unity, Unreal, Blender and avatar apps"),
    "lsl": ("gaitcast.clients.cmd_lsl", "Lab Streaming Layer outlets of daemons' poses (one per subject, type MoCap)"),
    "control": ("gaitcast.clients.cmd_control", "ask a daemon for its status, reset its heading, record, reload its model"),
    "keys": ("gaitcast.clients.cmd_keys", "make CURVE key pairs for daemons and clients"),
}


def configure_logging(verbose: int = 0) -> None:
    """Log to stderr; under systemd (JOURNAL_STREAM set) with ``<N>`` level prefixes
    and no timestamps, since the journal adds its own."""
    level = logging.DEBUG if verbose > 0 else logging.INFO
    handler = logging.StreamHandler(sys.stderr)
    if os.environ.get("JOURNAL_STREAM"):
        prefixes = {logging.DEBUG: 7, logging.INFO: 6, logging.WARNING: 4, logging.ERROR: 3, logging.CRITICAL: 2}

        class _Journal(logging.Formatter):
            def format(self, record: logging.LogRecord) -> str:
                return f"<{prefixes.get(record.levelno, 6)}>{record.name}: {record.getMessage()}"

        handler.setFormatter(_Journal())
    else:
        handler.setFormatter(logging.Formatter("%(levelname)s %(name)s: %(message)s"))
    root = logging.getLogger()
    root.handlers[:] = [handler]
    root.setLevel(level)
    for noisy in ("matplotlib", "PIL", "numba"):
        logging.getLogger(noisy).setLevel(logging.WARNING)


def _usage() -> str:
    width = max(len(n) for n in COMMANDS)
    lines = [f"usage: gaitcast COMMAND [options]   (gaitcast {__version__})", "", "commands:"]
    lines += [f"  {name:<{width}}  {help_}" for name, (_, help_) in COMMANDS.items()]
    lines += ["", "gaitcast COMMAND --help shows a command's options."]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Run ``gaitcast``; returns the exit code."""
    argv = sys.argv[1:] if argv is None else list(argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(_usage())
        return 0 if argv else 2
    if argv[0] == "--version":
        print(__version__)
        return 0
    name, rest = argv[0], argv[1:]
    if name not in COMMANDS:
        print(f"gaitcast: unknown command {name!r}\n\n{_usage()}", file=sys.stderr)
        return 2
    return run_command(name, rest)


# Commands that close everything they own before they return (the daemon: its
# recording synced, its sockets closed with their linger), so their process may
# end without the interpreter's teardown, which here unloads the compiled kernels
# for a quarter of a second (over a second on a loaded machine): a stop that
# systemd and operators wait for.
EXIT_AT_ONCE = frozenset({"run"})


def entry(argv: list[str] | None = None) -> None:
    """The console scripts' entry point (``gaitcast``, ``gaitcastd``, ``python -m
    gaitcast``): :func:`main` on ``argv`` (default ``sys.argv[1:]``), then the exit
    (at once for :data:`EXIT_AT_ONCE`)."""
    argv = sys.argv[1:] if argv is None else list(argv)
    code = main(argv)
    if argv and argv[0] in EXIT_AT_ONCE:
        exit_at_once(code)
    sys.exit(code)


def exit_at_once(code: int) -> None:
    """End the process now with ``code``: ZeroMQ's queued messages get their
    sockets' linger (``destroy`` closes any socket left open), output and logs are
    flushed, then ``os._exit`` skips the interpreter's teardown."""
    import zmq

    zmq.Context.instance().destroy(linger=200)
    logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a closed pipe: nothing more can be said
            pass
    os._exit(code)


def run_command(name: str, rest: list[str]) -> int:
    """Run sub-command ``name`` with its arguments; returns the exit code."""
    configure_logging()
    module = importlib.import_module(COMMANDS[name][0])
    try:
        return int(module.main(rest))
    except GaitcastError as e:
        # One line per problem (a config file's mistakes come together), each a whole
        # message: a journal or a grep shows every one with its command.
        for line in str(e).splitlines() or [type(e).__name__]:
            print(f"gaitcast {name}: error: {line}", file=sys.stderr)
        return e.exit_code
    except BrokenPipeError:
        # Output piped into `head` and closed: not an error of ours.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 0
    except KeyboardInterrupt:
        print(f"gaitcast {name}: interrupted", file=sys.stderr)
        return 130
