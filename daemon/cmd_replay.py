"""``gaitcast replay``: feed a recording of raw sensor samples (``.gcr``, written by
the daemon with ``[record] enabled`` or the control channel's ``record-start``)
through the pipeline again.

The samples go through the same :class:`~gaitcast.daemon.pipeline.Pipeline`
(same model, same ``[runtime]`` settings: the recorded ones) and the same payload
code as the live daemon (:func:`~gaitcast.daemon.service.pose_fields`,
:func:`~gaitcast.daemon.service.imu_fields`); the messages are published on ZeroMQ
(``--bind``, an XPUB socket like the daemon's) and/or written to ``--output`` as a
msgpack stream: one msgpack array ``[topic, payload]`` (two ``bin``) per message,
the payload being the exact bytes published.

Determinism: with the same model and settings two replays give the same bytes,
message for message, whatever the machine load or ``--realtime``:

- The pipeline is fed the recorded events in file order: each sample as the
  daemon pushed it (float64, bit for bit), each silence flush
  (``Pipeline.flush(now_ns)``) at the recorded position with the recorded
  ``now_ns``, each heading reset (``Pipeline.re_anchor``). The flush is not
  re-derived from the receive times (the live loop decides it on its own clock,
  between reads), so the frame set, their ``seq`` and their contents are the live
  daemon's. A recording started mid-session (``record-start``) starts from a fresh
  pipeline: its frames are numbered from 0 and the belief starts again.
- ``t_capture_ns`` = the frame's recorded capture time (the receive time of the
  sample that completed it, or the flush's ``now_ns``; host monotonic ns) plus the
  recording's clock anchor (``started_wall_ns - started_mono_ns`` in its header):
  the live value to within the wall clock's slew since the recording started.
- ``t_sample_ns`` = the frame's instant through the live sensor-clock map (recorded
  with each sample) plus the same anchor.
- ``t_publish_ns`` = ``t_capture_ns`` (a replayed frame has no latency of its own).
- ``session`` and ``subject`` are the recording's.
- ``meta`` is sent first and then before every ``round(meta_interval_s * 30)``-th
  frame (counted in frames, not seconds); copies sent to new subscribers of
  ``--bind`` are not written to ``--output``. No ``status`` messages.

By default as fast as possible (with ``--bind``, as fast as the slowest
subscriber reads: nothing is dropped, a subscriber stalled for 5 s is); with
``--realtime`` paced by the recorded receive times, dropping for slow subscribers
like the daemon. ``--wait-subscriber S`` waits up to S seconds for a first
subscription before starting. A damaged recording is replayed up to its damage:
a torn tail and damaged records are skipped and counted in the summary; a file
that is not a recording is exit 65.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import os
import sys
import time
from typing import TYPE_CHECKING, Any

import msgpack
import numpy as np

from gaitcast.argtypes import positive_float
from gaitcast.errors import ConfigError, DataError, ModelError
from gaitcast.protocol import wire

if TYPE_CHECKING:  # the daemon's runtime is imported only when a replay runs
    from gaitcast.models.runtime.reconstructor import RuntimeConfig

log = logging.getLogger(__name__)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="gaitcast replay", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("recording", metavar="RECORDING", help="a .gcr file of the daemon")
    p.add_argument("--model", help="model file or 'default' (default: the recorded one if it still resolves, else the bundled one)")
    p.add_argument("--bind", action="append", metavar="ENDPOINT", help="publish on this ZeroMQ endpoint (XPUB); repeat for several")
    p.add_argument("--realtime", action="store_true", help="pace by the recorded receive times instead of as fast as possible")
    p.add_argument("--output", metavar="FILE.msgpack", help="write every published message ([topic, payload] msgpack arrays)")
    p.add_argument("--wait-subscriber", type=positive_float, metavar="S", help="with --bind: wait up to S seconds for a subscription first")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    return p


def recorded_runtime(settings: dict, where: str = "recording") -> RuntimeConfig:
    """The runtime settings a recording's header names; a setting it lacks (or
    leaves null) is what it did when the recording was made (:data:`RECORDED_BEFORE`),
    not today's default; settings this gaitcast does not know are logged and ignored."""
    from gaitcast.models.runtime.reconstructor import RECORDED_BEFORE, RuntimeConfig  # numba: only when replaying

    known = {f.name for f in dataclasses.fields(RuntimeConfig)}
    unknown = sorted(set(settings) - known)
    if unknown:
        log.warning("recorded runtime settings this gaitcast does not know, ignored: %s", ", ".join(unknown))
    merged = dict(RECORDED_BEFORE)
    merged.update({k: v for k, v in settings.items() if k in known and v is not None})
    try:
        return RuntimeConfig(**merged)
    except (TypeError, ValueError) as e:
        raise DataError(f"{where}: recorded runtime settings: {e}") from None


def recorded_rate(header: dict[str, Any], where: str = "recording") -> float:
    """The sensor rate a recording's header names, Hz (what the model's anti-alias
    filter is designed for); the sensor's default when it names none."""
    from gaitcast.daemon.config import SensorConfig

    rate = float((header.get("sensor") or {}).get("rate_hz") or 0.0)
    if rate > 0:
        return rate
    log.warning("%s names no sensor rate: replaying as %g Hz", where, SensorConfig.rate_hz)
    return SensorConfig.rate_hz


def choose_model(requested: str | None, header: dict[str, Any]) -> tuple[str, str]:
    """(model spec, why) for a replay of a recording with ``header``."""
    if requested:
        return requested, "as asked"
    recorded = (header.get("model") or {}).get("path") or "default"
    if recorded == "default" or os.path.isfile(recorded):
        return recorded, "as recorded"
    log.warning("the recorded model %s is gone: replaying with the bundled default (frames will differ from the live ones)", recorded)
    return "default", f"bundled default (recorded {recorded} is gone)"


class _Output:
    """Where the messages go: a msgpack stream file and/or a publisher."""

    def __init__(self, subject: str, path: str | None, publisher, realtime: bool) -> None:
        self.subject = subject
        try:
            self.file = open(path, "wb") if path else None  # noqa: SIM115 (closed by close())
        except OSError as e:
            raise ConfigError(f"--output {path}: {e.strerror or e}") from None
        self.publisher = publisher
        self.realtime = realtime
        self.messages = 0
        self.dropped = 0

    def send(self, kind: str, fields: dict[str, Any]) -> None:
        frames = wire.encode(self.subject, kind, fields)
        self.messages += 1
        if self.file is not None:
            self.file.write(msgpack.packb(frames, use_bin_type=True))
        pub = self.publisher
        if pub is None:
            return
        pub.poll_subscriptions()
        # Real time: the daemon's never-blocking send. Fast: XPUB_NODROP and a
        # blocking send with a timeout (backpressure instead of loss).
        if not pub.send_frames(frames, block=not (self.realtime or self.dropped)):
            # A subscriber stalled for the whole timeout: from here on drop as the
            # daemon does, rather than crawl at one message per timeout.
            if not self.dropped:
                log.warning("a subscriber stopped reading: dropping from now on (counted)")
            self.dropped += 1

    def close(self) -> None:
        if self.file is not None:
            self.file.close()
        if self.publisher is not None:
            # As fast as possible, the last messages may still be queued for a slow
            # subscriber: give them time to leave (the daemon's 0.2 s in real time).
            self.publisher.close(linger_ms=200 if self.realtime else 5000)


def replay(args: argparse.Namespace) -> dict[str, Any]:
    """Run one replay; returns the summary."""
    from gaitcast.daemon.pipeline import Pipeline
    from gaitcast.daemon.publisher import Publisher
    from gaitcast.daemon.recording import Flush, ReAnchor, RecordingReader
    from gaitcast.daemon.sensor import ImuSample
    from gaitcast.daemon.service import imu_fields, meta_fields, pose_fields
    from gaitcast.models.learning.hmm import HierarchicalModel
    from gaitcast.models.motion.samples import resolve_model
    from gaitcast.models.sensor.features import FRAME_RATE

    t_start = time.monotonic()
    reader = RecordingReader(args.recording)
    h = reader.header
    subject, session = h["subject"], h["session"]
    try:
        wire.check_subject(subject)
    except Exception:
        raise DataError(f"{args.recording}: header subject {subject!r} is not a valid subject id") from None
    spec, why = choose_model(args.model, h)
    try:
        model = HierarchicalModel.load(resolve_model(spec))
    except ModelError as e:
        raise ConfigError(f"--model: {e}") from None
    recorded_hash = (h.get("model") or {}).get("hash", "")
    if recorded_hash and model.sha256 != recorded_hash:
        log.warning("model %s (%s) is not the recorded one (%s): frames will differ from the live ones", spec, model.sha256[:12], recorded_hash[:12])
    runtime = recorded_runtime(h.get("runtime") or {}, args.recording)
    publish = h.get("publish") or {}
    with_imu = bool(publish.get("imu", True))
    meta_every = max(1, round(float(publish.get("meta_interval_s", 1.0)) * FRAME_RATE))
    pipe = Pipeline(model, runtime, sample_rate=recorded_rate(h, args.recording))
    pipe.warm_up()
    offset = int(h["started_wall_ns"]) - int(h["started_mono_ns"])
    meta = meta_fields(model, spec, subject, session, pipe.features.names, pipe.reconstructor.hips, pipe.reconstructor.estimator)
    if reader.sensor_info is not None:
        meta["sensor_serial"] = reader.sensor_info.serial

    publisher = None
    if args.bind:
        publisher = Publisher(subject, args.bind, meta)
        if not args.realtime:
            import zmq

            publisher.socket.setsockopt(zmq.XPUB_NODROP, 1)
            publisher.socket.setsockopt(zmq.SNDTIMEO, 5000)
        for endpoint in publisher.endpoints:
            print(f"publishing {endpoint}", flush=True)
        if args.wait_subscriber:
            deadline = time.monotonic() + args.wait_subscriber
            while not publisher.subscriptions and time.monotonic() < deadline:
                publisher.poll_subscriptions()
                time.sleep(0.01)
    out = _Output(subject, args.output, publisher, args.realtime)
    frames = 0
    first_ns = last_ns = None
    t0 = time.monotonic()
    warmed = t0 - t_start

    def send(frame) -> None:
        nonlocal frames
        if frames % meta_every == 0:
            if reader.sensor_info is not None:  # the sensor's identity as recorded so far
                meta["sensor_serial"] = reader.sensor_info.serial
            out.send("meta", meta)
        fields = pose_fields(frame, session, offset)
        fields["t_publish_ns"] = fields["t_capture_ns"]
        out.send("pose", fields)
        if with_imu:
            out.send("imu", imu_fields(frame))
        frames += 1

    try:
        for event in reader.events():
            if isinstance(event, ImuSample):
                at_ns = event.receive_ns
            elif isinstance(event, Flush):
                at_ns = event.now_ns
            else:
                at_ns = None
            if at_ns is not None:
                first_ns = at_ns if first_ns is None else first_ns
                last_ns = at_ns
            if args.realtime and at_ns is not None:
                wait = t0 + (at_ns - first_ns) / 1e9 - time.monotonic()
                if wait > 0:
                    time.sleep(wait)
            if isinstance(event, ImuSample):
                pipe.push(event, send)
            elif isinstance(event, Flush):
                pipe.flush(event.now_ns, send)
            elif isinstance(event, ReAnchor):
                pipe.re_anchor(np.array(event.position, dtype=np.float64), event.heading)
    finally:
        out.close()
    st = reader.stats
    summary = {
        "recording": args.recording,
        "subject": subject,
        "session": session,
        "model": spec,
        "model_choice": why,
        "model_hash": model.sha256,
        "samples": st.samples,
        "flushes": st.flushes,
        "re_anchors": st.re_anchors,
        "frames": frames,
        "messages": out.messages,
        "dropped": out.dropped,
        "corrupt_records": st.corrupt_records,
        "torn_bytes": st.torn_bytes,
        "complete": st.complete,
        "recorded_s": round((last_ns - first_ns) / 1e9, 3) if first_ns is not None else 0.0,
        "warm_up_s": round(warmed, 3),
        "replay_s": round(time.monotonic() - t0, 3),
        "output": args.output or "",
        "endpoints": publisher.endpoints if publisher is not None else [],
    }
    return summary


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    summary = replay(args)
    if args.json:
        print(json.dumps(summary))
    else:
        damage = []
        if summary["torn_bytes"]:
            damage.append(f"torn tail of {summary['torn_bytes']} bytes skipped")
        if summary["corrupt_records"]:
            damage.append(f"{summary['corrupt_records']} damaged records skipped")
        if not summary["complete"]:
            damage.append("no end record (the recording was cut short)")
        print(
            f"replayed {summary['samples']} samples -> {summary['frames']} frames ({summary['flushes']} silence flushes) "
            f"in {summary['replay_s']:.2f} s (+{summary['warm_up_s']:.2f} s start-up), model {summary['model']} ({summary['model_choice']})"
            + (f"; {'; '.join(damage)}" if damage else "")
            + (f"; written to {summary['output']}" if summary["output"] else ""),
            file=sys.stdout if not summary["endpoints"] else sys.stderr,
        )
    return 0
