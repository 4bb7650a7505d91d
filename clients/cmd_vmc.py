"""``gaitcast vmc``: daemons' poses as VMC (OSC over UDP) for game engines and avatar apps.

    gaitcast vmc [--endpoint tcp://127.0.0.1:5555 ...] [--subject ped07 ...]
                 [--to HOST:PORT ...] [--duration S]

Subscribes at a daemon or a broker and sends one OSC bundle per pose (30 per
second) to each receiver (default 127.0.0.1:39539, VMC's port): the root
transform, every humanoid bone by Unity's ``HumanBodyBones`` name, ``/VMC/Ext/OK``
and ``/VMC/Ext/T`` (the layout and the conversion to Unity's left-handed frame:
``gaitcast/protocol/vmc.py``). Without ``--subject`` the first subject seen
drives every receiver; with several subjects give one ``--to`` per ``--subject``,
paired in order (one avatar per receiver). A daemon can send VMC itself
(``[vmc] to`` in its config), without this process.
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import time

from gaitcast.argtypes import positive_float, subject_id
from gaitcast.clients.subscriber import PoseFrame, Subscriber
from gaitcast.errors import ConfigError, DataError
from gaitcast.protocol.vmc import DEFAULT_PORT, VmcSender, parse_target
from gaitcast.protocol.wire import FLAG_NO_SAMPLES

log = logging.getLogger(__name__)


def _target(text: str) -> tuple[str, int]:
    try:
        return parse_target(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="gaitcast vmc", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--endpoint", action="append", help="daemon or broker endpoint; repeat for several (default tcp://127.0.0.1:5555)")
    p.add_argument("--subject", action="append", type=subject_id, help="subject to send; repeat for several (default: the first one seen)")
    p.add_argument("--to", action="append", type=_target, metavar="HOST:PORT", help=f"VMC receiver; repeat for several (default 127.0.0.1:{DEFAULT_PORT})")
    p.add_argument("--duration", type=positive_float, help="stop after this many seconds")
    p.add_argument("--server-key", help="CURVE: the daemon's public key file")
    p.add_argument("--client-key", help="CURVE: this client's secret key file")
    return p


def routes(subjects: list[str] | None, targets: list[tuple[str, int]]) -> dict[str | None, list[tuple[str, int]]]:
    """Which receivers each subject drives (key None: the first subject seen).

    Raises
    ------
    ConfigError
        Several subjects but not one receiver each.
    """
    if not subjects:
        return {None: targets}
    if len(subjects) == 1:
        return {subjects[0]: targets}
    if len(targets) != len(subjects):
        raise ConfigError(f"{len(subjects)} subjects need one --to each, paired in order (got {len(targets)} --to)")
    return {s: [t] for s, t in zip(subjects, targets)}


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    plan = routes(args.subject, args.to or [("127.0.0.1", DEFAULT_PORT)])
    senders: dict[str | None, VmcSender] = {s: VmcSender(t) for s, t in plan.items()}
    stop: list[int] = []
    signal.signal(signal.SIGTERM, lambda *a: stop.append(1))
    start = time.monotonic()
    only = args.subject[0] if args.subject and len(args.subject) == 1 else None
    frames = 0
    try:
        with Subscriber(args.endpoint or ["tcp://127.0.0.1:5555"], only, server_key=args.server_key, client_key=args.client_key) as sub:
            while not stop:
                left = None if args.duration is None else args.duration - (time.monotonic() - start)
                if left is not None and left <= 0:
                    break
                frame = sub.receive(timeout=0.2 if left is None else min(0.2, left))
                if not isinstance(frame, PoseFrame):
                    continue
                if None in senders:  # the first subject seen takes the receivers
                    senders[frame.subject] = senders.pop(None)
                    log.info("sending gaitcast/%s/ as VMC to %s", frame.subject, _where(plan[None]))
                sender = senders.get(frame.subject)
                if sender is None:
                    continue
                try:
                    if sender.use(frame.skeleton.meta):
                        log.info("gaitcast/%s/: %d bones to %s", frame.subject, len(sender.encoder.bones), _where([a for _, a in sender.addresses]))
                except DataError as e:
                    raise DataError(f"gaitcast/{frame.subject}/: {e}") from None
                f = frame.fields
                sender.send(frame.rotations, f["root_position"], f["heading"], not f["flags"] & FLAG_NO_SAMPLES)
                frames += 1
    except KeyboardInterrupt:
        pass
    finally:
        for sender in senders.values():
            sender.close()
    errors = sum(s.send_errors for s in senders.values())
    print(f"vmc: {frames} frames sent as bundles, {errors} send errors", file=sys.stderr)
    return 0


def _where(targets) -> str:
    return ", ".join(f"{t[0]}:{t[1]}" for t in targets)
