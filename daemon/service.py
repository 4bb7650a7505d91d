"""The daemon: sensor -> pipeline -> publisher, driven by one 30 Hz tick.

Start-up order (each step logged, each failure a clear error): configuration,
model load, kernel warm-up, socket bind, sensor connect (the driver retries by
itself with backoff, so a missing device is a state, not an exit). Then the loop:
wait for samples at most until the next tick, push them through the pipeline,
publish every completed frame, and once a second the ``meta`` and ``status``
messages. :meth:`Daemon.stop` (SIGTERM, SIGINT) ends the loop within one tick.
"""

from __future__ import annotations

import logging
import os
import socket
import threading
import time
import uuid
from collections.abc import Callable
from typing import Any

import numpy as np

from gaitcast import __version__
from gaitcast.daemon.config import DaemonConfig
from gaitcast.errors import ConfigError, ModelError
from gaitcast.daemon.pipeline import MAX_GAP_S, Frame, Pipeline
from gaitcast.daemon.publisher import Publisher
from gaitcast.daemon.sensor import ThreeSpaceSensor
from gaitcast.models.features import FRAME_RATE
from gaitcast.models.hmm import HierarchicalModel
from gaitcast.models.runtime import phase_names
from gaitcast.models.samples import resolve_model
from gaitcast.protocol import wire
from gaitcast.protocol.wire import pack_floats

log = logging.getLogger(__name__)

TICK_S = 1.0 / FRAME_RATE


def meta_fields(model: HierarchicalModel, model_spec: str, subject: str, session: str, features: list[str], hips: int) -> dict[str, Any]:
    """The ``meta`` message of a daemon serving ``model``."""
    a = model.arrays
    return {
        "subject": subject,
        "session": session,
        "rate_hz": FRAME_RATE,
        "joints": list(model.meta["skeleton"]["names"]),
        "parents": [int(p) for p in a["skeleton_parents"]],
        "offsets": [[float(v) for v in row] for row in np.asarray(a["skeleton_offsets"], dtype=np.float64)],
        "root": int(hips),
        "phases": phase_names(model),
        "daemon_version": __version__,
        "host": socket.gethostname(),
        "sensor_serial": "",
        "model_id": os.path.basename(model_spec) if model_spec != "default" else "default",
        "model_hash": model.sha256,
        "imu_features": features,
        "licence": model.meta.get("licence", ""),
        **{k: wire.FIELDS["meta"][k] for k in ("axes", "rotation", "root_delta_frame")},
    }


class Percentiles:
    """p50 and p99 of the last ``size`` values (a preallocated ring)."""

    def __init__(self, size: int = 300) -> None:
        self._values = np.zeros(size)
        self._n = 0

    def add(self, value: float) -> None:
        self._values[self._n % len(self._values)] = value
        self._n += 1

    def summary(self) -> tuple[float, float]:
        if not self._n:
            return 0.0, 0.0
        p50, p99 = np.percentile(self._values[: min(self._n, len(self._values))], [50, 99])
        return float(p50), float(p99)


class Daemon:
    """One sensor, one model, one publisher.

    Parameters
    ----------
    config : DaemonConfig
    on_tick : callable, optional
        Called once per tick from the loop (the systemd watchdog ping goes here:
        a stuck pipeline stops calling it).
    """

    def __init__(self, config: DaemonConfig, on_tick: Callable[[], None] | None = None) -> None:
        self.config = config
        self.on_tick = on_tick
        self.session = uuid.uuid4().hex[:12]
        self._stop = threading.Event()
        self.model: HierarchicalModel | None = None
        self.pipeline: Pipeline | None = None
        self.publisher: Publisher | None = None
        self.sensor: ThreeSpaceSensor | None = None
        self.latency_ms = Percentiles()
        self.inference_ms = Percentiles()
        self.frames = 0
        self.errors = 0
        """Unexpected errors survived by the loop (``status.errors``)."""
        self.running = False
        """True once :meth:`run` has started its loop."""
        self._error_kinds: set[str] = set()
        self.started = time.monotonic()

    # --- start-up, in order ---

    def load(self) -> None:
        """Model load and kernel warm-up."""
        cfg = self.config
        t0 = time.monotonic()
        try:
            self.model = HierarchicalModel.load(resolve_model(cfg.model.path))
        except ModelError as e:
            # The model is configuration: exit 78, which the unit does not restart on.
            raise ConfigError(f"model.path: {e}") from None
        log.info("model %s loaded: %d states, %s (%.1f s)", cfg.model.path, self.model.num_states, self.model.sha256[:12], time.monotonic() - t0)
        t0 = time.monotonic()
        self.pipeline = Pipeline(self.model, cfg.runtime)
        self.pipeline.warm_up()
        log.info("kernels warm (%.1f s)", time.monotonic() - t0)

    def bind(self) -> list[str]:
        """Bind the publisher; returns the bound endpoints."""
        cfg, pipe = self.config, self.pipeline
        meta = meta_fields(self.model, cfg.model.path, cfg.subject, self.session, pipe.features.names, pipe.reconstructor.hips)
        self.publisher = Publisher(cfg.subject, cfg.publish.bind, meta, cfg.publish.send_hwm)
        for endpoint in self.publisher.endpoints:
            log.info("publishing gaitcast/%s/ on %s", cfg.subject, endpoint)
        return self.publisher.endpoints

    def connect(self) -> None:
        """Start the sensor driver (connects and reconnects in its own thread)."""
        s = self.config.sensor
        self.sensor = ThreeSpaceSensor(s.url, rate=s.rate_hz, stall_timeout=s.stall_timeout_s)
        self.sensor.start()
        log.info("sensor %s: connecting at %g Hz", s.url, s.rate_hz)

    def start(self) -> list[str]:
        """Every start-up step; returns the bound endpoints."""
        self.load()
        endpoints = self.bind()
        self.connect()
        return endpoints

    # --- the loop ---

    def stop(self) -> None:
        """Ask the loop to end (safe from a signal handler or another thread)."""
        self._stop.set()

    def run(self, duration: float | None = None) -> None:
        """The 30 Hz loop until :meth:`stop` (or ``duration`` seconds)."""
        pub, sensor, pipe = self.publisher, self.sensor, self.pipeline
        interval = self.config.publish.meta_interval_s
        self.started = now = time.monotonic()
        next_tick = now + TICK_S
        next_status = now
        last = (now, 0, 0)  # time, samples, frames at the last status
        state = None
        self.running = True
        silent_after_ns = int(MAX_GAP_S * 1e9)
        last_sample_ns = 0
        while not self._stop.is_set():
            now = time.monotonic()
            if duration is not None and now - self.started >= duration:
                break
            samples = sensor.read(timeout=max(0.0, min(next_tick - now, TICK_S)))
            for sample in samples:
                self._guarded("processing a sample", lambda: [self._publish(f) for f in pipe.push(sample)])
            if samples:
                last_sample_ns = samples[-1].receive_ns
            elif last_sample_ns and time.monotonic_ns() - last_sample_ns > silent_after_ns:
                # The sensor went silent: publish its last frame now, not when (if) it is back.
                self._guarded("closing the last frame", lambda: [self._publish(f) for f in pipe.flush(time.monotonic_ns())])
                last_sample_ns = 0
            pub.poll_subscriptions()
            now = time.monotonic()
            if now >= next_tick:
                next_tick = max(next_tick + TICK_S, now)  # a late tick is not repeated
                if self.on_tick is not None:
                    self.on_tick()
            if sensor.state != state:
                state = sensor.state
                if sensor.info is not None and pub.meta["sensor_serial"] != sensor.info.serial:
                    pub.meta["sensor_serial"] = sensor.info.serial
                    pub.send_meta()
                log.info("sensor %s%s", state.value, f": {sensor.last_error}" if sensor.last_error else "")
            if now >= next_status:
                counters = sensor.counters
                span = max(now - last[0], 1e-9)
                rates = ((counters.samples - last[1]) / span, (self.frames - last[2]) / span)
                last = (now, counters.samples, self.frames)
                pub.send_meta()
                pub.send("status", self.status(rates))
                next_status = now + interval

    def _guarded(self, what: str, work: Callable[[], object]) -> None:
        """Run ``work``; an unexpected error is counted and logged (its first
        occurrence of each kind with the traceback), and the daemon goes on."""
        try:
            work()
        except Exception as e:
            self.errors += 1
            kind = f"{type(e).__name__} while {what}"
            if kind not in self._error_kinds:
                self._error_kinds.add(kind)
                log.exception("%s (counted in status.errors; later ones of this kind are not logged)", kind)

    def _publish(self, frame: Frame) -> None:
        pose = frame.pose
        realtime_offset = time.time_ns() - time.monotonic_ns()
        fields = {
            "seq": frame.seq,
            "session": self.session,
            "t_sensor": frame.sensor_time,
            "t_capture_ns": frame.capture_ns + realtime_offset,
            "rot": pack_floats(pose.rotations),
            "root_delta": [float(v) for v in pose.root_delta],
            "yaw_delta": float(pose.yaw_delta),
            "root_height": pose.root_height,
            "root_position": [float(v) for v in pose.root_position],
            "heading": float(pose.heading),
            "phase": pose.phase,
            "posterior": pack_floats(pose.phase_posterior),
            "confidence": float(pose.confidence),
            "contacts": [float(pose.contacts[0]), float(pose.contacts[1])],
            "flags": frame.flags,
            "epoch": frame.epoch,
        }
        fields["t_publish_ns"] = time.time_ns()
        self.publisher.send("pose", fields)
        self.latency_ms.add((time.monotonic_ns() - frame.capture_ns) / 1e6)
        self.inference_ms.add(frame.inference_ns / 1e6)
        if self.config.publish.imu:
            self.publisher.send("imu", {"seq": frame.seq, "features": pack_floats(frame.features), "t_sensor": frame.sensor_time, "samples": frame.samples})
        self.frames += 1

    def status(self, rates: tuple[float, float] = (0.0, 0.0)) -> dict[str, Any]:
        """The ``status`` message's fields now."""
        c = self.sensor.counters
        lat, inf = self.latency_ms.summary(), self.inference_ms.summary()
        return {
            "state": self.sensor.state.value,
            "session": self.session,
            "t_ns": time.time_ns(),
            "uptime_s": round(time.monotonic() - self.started, 3),
            "frames": self.frames,
            "input_rate_hz": round(rates[0], 2),
            "output_rate_hz": round(rates[1], 2),
            "samples": c.samples,
            "dropped": c.dropped,
            "corrupt": c.corrupt,
            "resyncs": c.resyncs,
            "gaps": c.gaps,
            "reconnects": c.reconnects,
            "empty_frames": self.pipeline.empty_frames,
            "errors": self.errors,
            "send_dropped": self.publisher.send_dropped,
            "inference_ms_p50": round(inf[0], 3),
            "inference_ms_p99": round(inf[1], 3),
            "latency_ms_p50": round(lat[0], 3),
            "latency_ms_p99": round(lat[1], 3),
            "subscribers": self.publisher.subscriptions,
            "last_error": self.sensor.last_error or "",
        }

    def close(self) -> None:
        """Stop the sensor, publish a last ``status`` (state ``stopped``) and close
        the socket (idempotent)."""
        if self.sensor is not None:
            if not self.sensor.stop(timeout=0.8):
                log.warning("sensor thread did not stop within 0.8 s")
            if self.publisher is not None:
                self.publisher.send("status", dict(self.status(), state="stopped"))
            self.sensor = None
        if self.publisher is not None:
            self.publisher.close()
            self.publisher = None
