"""``gaitcast lsl``: daemons' poses as Lab Streaming Layer streams, one per subject.

Subscribes to daemons (or a broker) and makes one LSL outlet per subject: name
``gaitcast <subject>``, type ``MoCap``, 30 Hz, float32, ``source_id`` the subject's
sensor serial number. Per pose one sample: each joint's local rotation (w, x, y, z,
in the order of the daemon's ``meta.joints``), then root position x, y, z (metres,
world, Y up), heading (rad), gait phase index (-1: none), confidence, and the left
and right foot contact probabilities. Channel labels, types and units, the skeleton,
the phase names, the conventions, the model's hash and licence are in the stream's
description (XDF's MoCap meta-data; ``gaitcast.clients.lsl_outlet`` says where it
deviates). Each sample is stamped with the frame's instant (``t_sample_ns``: the
sensor's clock mapped onto the daemon host's) on LSL's clock (exact on the
daemon's host; from another PC as good as NTP keeps the clocks).

A subject's outlet is made when its ``meta`` names its sensor (or at its first pose
if the daemon never does) and lives as long as this command: a restarted daemon (a
new session) with the same joint count and sensor keeps streaming into it. Another
joint count (a model of another body) or another sensor gets a new outlet (a new
stream: LSL inlets of the old one do not follow it). Restarted, this command makes
the same streams again (same name, type, channel count, ``source_id``), and the
inlets that had them (LabRecorder's, say) recover by themselves. One log line per
outlet made. Needs pylsl: ``pip install 'gaitcast[lsl]'``.
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import time
from typing import TYPE_CHECKING, Any

import zmq

from gaitcast.argtypes import positive_float, subject_id
from gaitcast.clients.subscriber import PoseFrame, Subscriber
from gaitcast.errors import GaitcastError
from gaitcast.protocol import wire
from gaitcast.protocol.wire import Message

if TYPE_CHECKING:
    from gaitcast.clients.lsl_outlet import LslClock

log = logging.getLogger(__name__)

DEFAULT_ENDPOINT = "tcp://127.0.0.1:5555"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="gaitcast lsl", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--connect", "--endpoint", dest="connect", action="append", metavar="ENDPOINT",
                   help=f"daemon or broker endpoint; repeat for several (default {DEFAULT_ENDPOINT})")
    p.add_argument("--subject", type=subject_id, action="append", help="only this subject; repeat for several (default: every subject)")
    p.add_argument("--duration", type=positive_float, metavar="S", help="stop after S seconds")
    p.add_argument("--server-key", help="CURVE: the daemon's (or broker's) public key file")
    p.add_argument("--client-key", help="CURVE: this client's secret key file")
    return p


def _import_lsl():
    """:mod:`~gaitcast.clients.lsl_outlet` and pylsl, or a GaitcastError (exit 1, as
    for the other optional extras) saying how to install them (pylsl raises
    RuntimeError when it finds no liblsl)."""
    try:
        import pylsl

        from gaitcast.clients import lsl_outlet
    except (ImportError, RuntimeError, OSError) as e:
        raise GaitcastError(f"gaitcast lsl needs pylsl (with its liblsl): pip install 'gaitcast[lsl]' ({e})") from None
    return pylsl, lsl_outlet


class _Outlet:
    """One subject's outlet, its sample buffer and what it is bound to."""

    def __init__(self, pylsl, lsl_outlet, subject: str, meta: dict[str, Any]) -> None:
        self.key = lsl_outlet.outlet_key(meta)
        self.info = lsl_outlet.stream_info(subject, meta)
        self.outlet = pylsl.StreamOutlet(self.info)
        self.sample = lsl_outlet.new_sample(len(meta["joints"]))
        self.last_ts = float("-inf")
        self.pushed = 0


class Bridge:
    """Subjects' poses into their outlets.

    Parameters
    ----------
    clock : LslClock
        Wall clock -> LSL clock.
    subjects : set of str, optional
        Only these subjects (None: all).
    """

    def __init__(self, clock: LslClock, subjects: set[str] | None = None) -> None:
        self._pylsl, self._lsl = _import_lsl()
        self.clock = clock
        self.subjects = subjects
        self.outlets: dict[str, _Outlet] = {}
        self.created = 0

    def _make(self, subject: str, meta: dict[str, Any], why: str) -> _Outlet:
        out = self.outlets[subject] = _Outlet(self._pylsl, self._lsl, subject, meta)
        self.created += 1
        log.info(
            "outlet %r (type %s, source_id %s, %d channels: %d joints) %s, session %s",
            out.info.name(), out.info.type(), out.info.source_id(), out.info.channel_count(), len(meta["joints"]), why, meta.get("session", ""),
        )
        return out

    def _current(self, subject: str, meta: dict[str, Any], at_pose: bool) -> _Outlet | None:
        out = self.outlets.get(subject)
        if out is None:
            # Without the serial the stream's source_id would change a moment later,
            # when the sensor connects; wait for it unless poses already come.
            if meta.get("sensor_serial") or at_pose:
                return self._make(subject, meta, "made")
            return None
        if self._lsl.needs_new_outlet(out.key, meta):
            count, serial, phases = self._lsl.outlet_key(meta)
            if count != out.key[0]:
                why = f"made (the body changed: {out.key[0]} -> {count} channels)"
            elif phases != out.key[2]:
                why = f"made (the model's phases changed: {len(out.key[2])} -> {len(phases)})"
            else:
                why = f"made (the sensor changed: {out.key[1] or 'not known'} -> {serial})"
            self.outlets.pop(subject)
            del out  # the old stream goes away before the new one appears
            return self._make(subject, meta, why)
        return out

    def on_meta(self, msg: Message) -> None:
        """A subject's ``meta``: its outlet, made or replaced if it needs to be."""
        if self.subjects is None or msg.subject in self.subjects:
            self._current(msg.subject, msg.fields, at_pose=False)

    def on_pose(self, frame: PoseFrame) -> None:
        """Push ``frame`` into its subject's outlet, stamped with its capture time."""
        if self.subjects is not None and frame.subject not in self.subjects:
            return
        out = self._current(frame.subject, frame.skeleton.meta, at_pose=True)
        # The frame's instant through the daemon's sensor-clock map; an older
        # daemon's arrival time; the bridge's clock for one older still.
        t_ns = int(frame.fields["t_sample_ns"]) or int(frame.fields["t_capture_ns"])
        ts = self.clock(t_ns) if t_ns > 0 else self._pylsl.local_clock()
        if ts <= out.last_ts:
            # LSL stamps must increase (frames completed by one sample share an
            # older daemon's capture time; a sensor-clock map that stepped back).
            ts = out.last_ts + 1e-6
        out.last_ts = ts
        # push_chunk of one contiguous float32 sample hands liblsl the buffer itself
        # (push_sample would copy it into a new ctypes array per frame).
        out.outlet.push_chunk(self._lsl.pose_sample(frame, out.sample), ts)
        out.pushed += 1

    def close(self) -> None:
        self.outlets.clear()


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    _, lsl_outlet = _import_lsl()
    endpoints = args.connect or [DEFAULT_ENDPOINT]
    subjects = list(dict.fromkeys(args.subject or []))
    stop: list[int] = []
    old = {s: signal.signal(s, lambda *a: stop.append(1)) for s in (signal.SIGTERM, signal.SIGINT)}
    bridge = Bridge(lsl_outlet.LslClock.measure(), set(subjects) or None)
    start = time.monotonic()
    try:
        with Subscriber(endpoints, subjects[0] if subjects else None, server_key=args.server_key, client_key=args.client_key) as sub:
            for more in subjects[1:]:
                sub.socket.setsockopt(zmq.SUBSCRIBE, wire.subject_prefix(more))
            print(f"subscribed {' '.join(endpoints)}", flush=True)  # first stdout line: ready
            while not stop:
                left = None if args.duration is None else args.duration - (time.monotonic() - start)
                if left is not None and left <= 0:
                    break
                out = sub.receive(timeout=0.2 if left is None else min(0.2, left))
                if isinstance(out, PoseFrame):
                    bridge.on_pose(out)
                elif isinstance(out, Message) and out.kind == "meta":
                    bridge.on_meta(out)
            c = sub.counters
    finally:
        pushed = {s: o.pushed for s, o in bridge.outlets.items()}
        bridge.close()
        for s, handler in old.items():
            signal.signal(s, handler)
    print(f"lsl: {bridge.created} outlets made, samples pushed {pushed}, {c.missed} poses missed in gaps, {c.bad} bad messages",
          file=sys.stderr)
    return 0
