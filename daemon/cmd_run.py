"""``gaitcast run`` (and ``gaitcastd``): the daemon.

Reads a 3-Space sensor, reconstructs the full-body pose at 30 Hz and publishes it
as wire protocol v1 (``protocol/SPEC.md``) on ZeroMQ. Configuration: a TOML file
(``--config``, see ``deploy/gaitcast.example.toml``) and the overrides below.
``--check-config`` checks what start-up checks without taking anything (every
mistake of the file, the endpoints' transport and address, the model, the CURVE
key files, the recording folder; no socket is bound, so it can run beside the
daemon), then prints the effective configuration and exits (78 if invalid).
SIGTERM or SIGINT stops it within a second (about 20 ms here: once it has closed
its sensor, sockets and recording, the process ends without the interpreter's
teardown, :func:`gaitcast.cli.exit_at_once`).
"""

from __future__ import annotations

import argparse
import json
import logging
import signal
import sys

from gaitcast.argtypes import positive_float
from gaitcast.daemon.config import check_resources, load_config, to_toml
from gaitcast.daemon.sensor import FIRMWARE_CHOICES
from gaitcast.daemon.service import Daemon

log = logging.getLogger(__name__)


def build_parser(prog: str = "gaitcast run") -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=prog, description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config", help="TOML configuration file")
    p.add_argument("--serial-url", help="sensor's pyserial URL (overrides sensor.url)")
    p.add_argument("--model", help="model file, or 'default' for the bundled one (overrides model.path)")
    p.add_argument("--subject", help="subject id in topics (overrides subject)")
    p.add_argument("--bind", action="append", help="ZeroMQ endpoint to publish on; repeat for several (overrides publish.bind)")
    p.add_argument("--rate", type=positive_float, help="sensor's native rate, Hz (overrides sensor.rate_hz)")
    p.add_argument("--firmware", choices=FIRMWARE_CHOICES, help="sensor protocol generation (overrides sensor.firmware; default auto)")
    p.add_argument("--control", help="control channel endpoint, '' for none (overrides control.bind)")
    p.add_argument("--vmc", action="append", metavar="HOST:PORT", help="also send the poses as VMC to this receiver; repeat for several (overrides vmc.to)")
    p.add_argument("--check-config", action="store_true", help="check the configuration as start-up would, without binding or opening anything; print it (TOML, or JSON with --json) and exit")
    p.add_argument("--json", action="store_true", help="with --check-config: JSON instead of TOML")
    p.add_argument("--duration", type=positive_float, help="stop after this many seconds (tests, benchmarks)")
    return p


def overrides(args: argparse.Namespace) -> dict:
    """The command line's overrides as dotted config keys."""
    pairs = {
        "sensor.url": args.serial_url, "model.path": args.model, "subject": args.subject, "publish.bind": args.bind,
        "sensor.rate_hz": args.rate, "sensor.firmware": args.firmware, "control.bind": args.control,
        "vmc.to": args.vmc,
    }
    return {k: v for k, v in pairs.items() if v is not None}


def main(argv: list[str] | None = None, prog: str = "gaitcast run") -> int:
    args = build_parser(prog).parse_args(argv)
    config = load_config(args.config, overrides(args))
    if args.check_config:
        check_resources(config, str(args.config) if args.config else "config")
        print(json.dumps(config.as_dict(), indent=2) if args.json else to_toml(config), end="" if not args.json else "\n")
        return 0
    daemon = Daemon(config)

    def on_signal(signum: int, frame) -> None:
        log.info("signal %s: stopping", signal.Signals(signum).name)
        if not daemon.running:
            raise SystemExit(0)  # still starting (a cold kernel compile takes seconds): stop now
        daemon.stop()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    try:
        endpoints = daemon.start()
        # One line on stdout per endpoint, for scripts and tests to read the ports.
        for endpoint in endpoints:
            print(f"publishing {endpoint}", flush=True)
        if daemon.control is not None:
            print(f"control {daemon.control.endpoint}", flush=True)
        daemon.run(args.duration)
    finally:
        daemon.close()
    log.info("stopped after %d frames", daemon.frames)
    return 0


def gaitcastd() -> None:
    """Entry point of ``gaitcastd`` (the same as ``gaitcast run``, for units); ends the process."""
    from gaitcast.cli import entry

    entry(["run", *sys.argv[1:]])
