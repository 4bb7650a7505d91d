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
import zmq

from gaitcast import __version__
from gaitcast.daemon.config import DaemonConfig
from gaitcast.daemon.control import ControlServer
from gaitcast.daemon.pipeline import MAX_GAP_S, Frame, Pipeline
from gaitcast.daemon.publisher import Publisher
from gaitcast.daemon.recording import RecordingError, RecordingWriter, clock_anchor, make_header, recording_name
from gaitcast.daemon.sd_notify import Notifier
from gaitcast.daemon.sensor import SensorState, ThreeSpaceSensor
from gaitcast.errors import ConfigError, ModelError
from gaitcast.models.learning.hmm import HierarchicalModel
from gaitcast.models.motion.samples import resolve_model
from gaitcast.models.runtime.reconstructor import phase_names, resolve_estimator
from gaitcast.models.sensor.features import FRAME_RATE
from gaitcast.protocol import wire
from gaitcast.protocol.vmc import VmcSender, parse_target
from gaitcast.protocol.wire import FLAG_NO_SAMPLES, pack_floats

log = logging.getLogger(__name__)

TICK_S = 1.0 / FRAME_RATE

STAGES = ("queue", "decimate", "inference", "encode", "send")
"""A frame's way out, in order (``status.stage_ms_*``): ``queue``, from the arrival
of the sample that completes it (its read from the port) to the loop getting it;
``decimate``, the sample channels and the decimation, up to the frame's start;
``inference``, the reconstruction; ``encode``, the pose message built and packed;
``send``, handed to ZeroMQ."""


def served_model(spec: str, estimator: str) -> HierarchicalModel:
    """The model a daemon serves, read into memory (a long-running process must not
    map a file an operator may overwrite in place), without the HMM's tables when
    ``estimator`` resolves to the learned one (13 MB of the bundled default).

    Raises
    ------
    ModelError
        The model cannot be loaded.
    """
    model = HierarchicalModel.load(resolve_model(spec), use_mmap=False)
    try:
        learned = resolve_estimator(model, estimator) == "learned"
    except ModelError:  # "learned" of a model without one: the pipeline says so
        learned = False
    return model.without_forward_tables() if learned else model


def meta_fields(model: HierarchicalModel, model_spec: str, subject: str, session: str, features: list[str], hips: int, estimator: str = "hmm") -> dict[str, Any]:
    """The ``meta`` message of a daemon serving ``model`` with ``estimator`` (``hmm`` or ``learned``)."""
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
        "humanoid": list(model.meta.get("humanoid", {}).get("bones", [])),
        "estimator": estimator,
        **{k: wire.FIELDS["meta"][k] for k in ("axes", "rotation", "root_delta_frame")},
    }


def pose_fields(frame: Frame, session: str, realtime_offset: int) -> dict[str, Any]:
    """The ``pose`` message of ``frame``, without ``t_publish_ns`` (the caller
    appends it last). The live daemon and ``gaitcast replay`` both build poses here.

    Parameters
    ----------
    frame : Frame
    session : str
    realtime_offset : int
        Host Unix ns minus host monotonic ns: maps ``frame.capture_ns`` and
        ``frame.sample_ns`` to the wall clock (``t_capture_ns``, ``t_sample_ns``).
    """
    pose = frame.pose
    return {
        "seq": frame.seq,
        "session": session,
        "t_sensor": frame.sensor_time,
        "t_capture_ns": frame.capture_ns + realtime_offset,
        "t_sample_ns": frame.sample_ns + realtime_offset,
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


def imu_fields(frame: Frame) -> dict[str, Any]:
    """The ``imu`` message of ``frame`` (live and replay)."""
    return {"seq": frame.seq, "features": pack_floats(frame.features), "t_sensor": frame.sensor_time, "samples": frame.samples}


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
    notifier : Notifier, optional
        systemd notifications (default: from ``$NOTIFY_SOCKET``, a no-op without
        it): ``READY`` when the loop starts, the watchdog from the tick (a stuck
        pipeline stops pinging), ``STATUS`` once a second, ``STOPPING`` at the end.
    """

    def __init__(self, config: DaemonConfig, notifier: Notifier | None = None) -> None:
        self.config = config
        self.notifier = notifier if notifier is not None else Notifier()
        self.session = uuid.uuid4().hex[:12]
        self._stop = threading.Event()
        self.model: HierarchicalModel | None = None
        self.pipeline: Pipeline | None = None
        self.publisher: Publisher | None = None
        self.sensor: ThreeSpaceSensor | None = None
        self.latency_ms = Percentiles()
        self.inference_ms = Percentiles()
        self.stage_ms = {stage: Percentiles() for stage in STAGES}
        """The latency budget: per stage of a frame's way out, its last 300 times."""
        self._woke_ns = 0  # when the loop last got samples from the sensor
        self.frames = 0
        self.errors = 0
        """Unexpected errors survived by the loop (``status.errors``)."""
        self.running = False
        """True once :meth:`run` has started its loop."""
        self.recording = None
        """The :class:`~gaitcast.daemon.recording.RecordingWriter` of raw samples, if any."""
        self.recording_error = ""
        """Why the last :meth:`start_recording` failed ("" if it did not)."""
        self.control: ControlServer | None = None
        self.vmc: VmcSender | None = None
        """``[vmc] to``: the poses as VMC bundles too."""
        self.model_spec = config.model.path
        """The model file in use (``reload-model`` changes it)."""
        self._rates = (0.0, 0.0)  # input and output rates at the last status
        self._authenticator = None
        self._error_kinds: set[str] = set()
        self.started = time.monotonic()

    # --- start-up, in order ---

    def load(self) -> None:
        """Model load and kernel warm-up."""
        cfg = self.config
        t0 = time.monotonic()
        try:
            self.model = served_model(cfg.model.path, cfg.runtime.estimator)
        except ModelError as e:
            # The model is configuration: exit 78, which the unit does not restart on.
            raise ConfigError(f"model.path: {e}") from None
        self.model_spec = cfg.model.path
        log.info("model %s loaded: %d states, %s (%.1f s)", cfg.model.path, self.model.num_states, self.model.sha256[:12], time.monotonic() - t0)
        t0 = time.monotonic()
        self.pipeline = Pipeline(self.model, cfg.runtime, sample_rate=cfg.sensor.rate_hz)
        self.pipeline.warm_up()
        log.info("kernels warm (%.1f s)", time.monotonic() - t0)

    def bind(self) -> list[str]:
        """Bind the publisher and the control channel (CURVE servers when
        ``[curve]`` is on); returns the publishing endpoints."""
        cfg, pipe = self.config, self.pipeline
        secret = cfg.curve.server_secret_key or None
        if secret:
            from gaitcast.protocol.security import start_authenticator

            self._authenticator = start_authenticator(zmq.Context.instance(), cfg.curve.authorized_clients)
            log.info("CURVE on: clients admitted from %s", cfg.curve.authorized_clients)
        meta = meta_fields(self.model, cfg.model.path, cfg.subject, self.session, pipe.features.names, pipe.reconstructor.hips, pipe.reconstructor.estimator)
        self.publisher = Publisher(cfg.subject, cfg.publish.bind, meta, cfg.publish.send_hwm, curve_secret=secret)
        for endpoint in self.publisher.endpoints:
            log.info("publishing gaitcast/%s/ on %s", cfg.subject, endpoint)
        if cfg.vmc.to:
            self.vmc = VmcSender([parse_target(t) for t in cfg.vmc.to])  # load_config checked them
            self.vmc.use(meta)
            log.info("sending VMC to %s", ", ".join(cfg.vmc.to))
        if cfg.control.bind:
            self.control = ControlServer(cfg.control.bind, self._control_handlers(), curve_secret=secret)
            log.info("control channel on %s", self.control.endpoint)
        return self.publisher.endpoints

    # --- the control channel's commands ---

    def _control_handlers(self) -> dict[str, Callable[[dict], dict]]:
        return {
            "status": lambda req: self.status(),
            "reset-heading": self._reset_heading,
            "record-start": lambda req: {"path": self.start_recording()},
            "record-stop": lambda req: self.stop_recording(),
            "reload-model": lambda req: self.reload_model(req.get("path")),
        }

    def _reset_heading(self, request: dict) -> dict:
        heading = float(request.get("heading", 0.0))
        position = request.get("position")
        if position is not None:
            position = np.array([float(v) for v in position], dtype=np.float64)
            if position.shape != (3,) or not np.isfinite(position).all():
                raise ValueError("position must be three finite numbers [x, y, z], metres")
        else:
            position = self.pipeline.reconstructor.root_position.copy()
        if not np.isfinite(heading):
            raise ValueError("heading must be finite, radians")
        self._record_re_anchor(position, heading)
        self.pipeline.re_anchor(position, heading)
        log.info("heading reset: root at %s facing %.3f rad", np.round(position, 3).tolist(), heading)
        return {"position": position.tolist(), "heading": heading}

    def reload_model(self, path: str | None = None) -> dict:
        """Load, validate and warm up a model, then swap it in at the root's current
        place (the next frame carries ``FLAG_RESET``); a bad file leaves the old one.

        Raises
        ------
        ConfigError
            The model cannot be loaded.
        """
        spec = path or self.config.model.path
        t0 = time.monotonic()
        try:
            model = served_model(spec, self.config.runtime.estimator)
        except ModelError as e:
            raise ConfigError(f"reload-model: {e}") from None
        old = self.pipeline
        try:
            pipe = Pipeline(model, self.config.runtime, sample_rate=self.config.sensor.rate_hz)
        except (ModelError, ConfigError) as e:  # runtime.estimator "learned" and a model without one; a rate its filter cannot run at
            raise ConfigError(f"reload-model: {spec}: {e}") from None
        pipe.warm_up()
        old.flush(time.monotonic_ns(), self._publish)  # the old model's last, open frame
        pipe.seq, pipe.epoch, pipe.empty_frames = old.seq, old.epoch, old.empty_frames  # its first frame is a reset: epoch + 1
        pipe.re_anchor(old.reconstructor.root_position.copy(), old.reconstructor.heading)
        self.pipeline, self.model, self.model_spec = pipe, model, spec
        meta = meta_fields(model, spec, self.config.subject, self.session, pipe.features.names, pipe.reconstructor.hips, pipe.reconstructor.estimator)
        meta["sensor_serial"] = self.publisher.meta.get("sensor_serial", "")
        self.publisher.meta = meta
        self.publisher.send_meta()
        if self.vmc is not None:
            self.vmc.use(meta)
        if self.recording is not None:  # a replay runs one model per file: continue in a new one
            self.stop_recording()
            self.start_recording()
        took = time.monotonic() - t0
        log.info("model %s reloaded: %d states, %s (%.1f s)", spec, model.num_states, model.sha256[:12], took)
        return {"model": spec, "model_hash": model.sha256, "states": model.num_states, "seconds": round(took, 2)}

    def connect(self) -> None:
        """Start the sensor driver (connects and reconnects in its own thread)."""
        s = self.config.sensor
        self.sensor = ThreeSpaceSensor(s.url, rate=s.rate_hz, stall_timeout=s.stall_timeout_s, firmware=s.firmware)
        self.sensor.start()
        log.info("sensor %s: connecting at %g Hz", s.url, s.rate_hz)

    def start(self) -> list[str]:
        """Every start-up step; returns the bound endpoints."""
        self.load()
        endpoints = self.bind()
        self.connect()
        if self.config.record.enabled:
            self._record_from_start()
        return endpoints

    # --- the loop ---

    def stop(self) -> None:
        """Ask the loop to end (safe from a signal handler or another thread)."""
        self._stop.set()

    def run(self, duration: float | None = None) -> None:
        """The 30 Hz loop until :meth:`stop` (or ``duration`` seconds)."""
        pub, sensor = self.publisher, self.sensor  # the pipeline is self.pipeline: reload-model swaps it
        interval = self.config.publish.meta_interval_s
        self.started = now = time.monotonic()
        next_tick = now + TICK_S
        next_status = now
        last = (now, 0, 0)  # time, samples, frames at the last status
        state = None
        self.running = True
        self.notifier.ready(f"publishing gaitcast/{self.config.subject}/ on {', '.join(pub.endpoints)}; sensor {sensor.state.value}")
        silent_after_ns = int(MAX_GAP_S * 1e9)
        last_sample_ns = 0
        while not self._stop.is_set():
            now = time.monotonic()
            if duration is not None and now - self.started >= duration:
                break
            # Woken by the sample that completes a frame, not by every sample; while
            # frames come, a tick's housekeeping waits for the next frame's wake-up
            # (at most a frame late) instead of waking the loop once more.
            wake_at = self.pipeline.next_frame_at
            slack = TICK_S if wake_at is not None and sensor.state == SensorState.STREAMING else 0.0
            samples = sensor.read(timeout=max(0.0, min(next_tick + slack - now, TICK_S + slack)), wake_at=wake_at)
            self._woke_ns = time.monotonic_ns()
            self._record(samples)
            if samples:
                self._guarded("processing samples", lambda: self.pipeline.push_many(samples, self._publish))
                last_sample_ns = samples[-1].receive_ns
            elif last_sample_ns and time.monotonic_ns() - last_sample_ns > silent_after_ns:
                # The sensor went silent: publish its last frame now, not when (if) it is back.
                flush_ns = time.monotonic_ns()
                self._record_flush(flush_ns)
                self._guarded("closing the last frame", lambda: self.pipeline.flush(flush_ns, self._publish))
                last_sample_ns = 0
            now = time.monotonic()
            if now >= next_tick:
                next_tick = max(next_tick + TICK_S, now)  # a late tick is not repeated
                self.notifier.tick()
                pub.poll_subscriptions()  # once a tick: a new subscriber has its meta within 33 ms
                if self.control is not None:
                    self._guarded("answering the control channel", self.control.poll)
            if sensor.state != state:
                state = sensor.state
                if sensor.info is not None and pub.meta["sensor_serial"] != sensor.info.serial:
                    pub.meta["sensor_serial"] = sensor.info.serial
                    pub.send_meta()
                log.info("sensor %s%s", state.value, f": {sensor.last_error}" if sensor.last_error and state.value != "streaming" else "")
            if now >= next_status:
                counters = sensor.counters
                span = max(now - last[0], 1e-9)
                self._rates = ((counters.samples - last[1]) / span, (self.frames - last[2]) / span)
                last = (now, counters.samples, self.frames)
                pub.send_meta()
                status = self.status()
                pub.send("status", status)
                self.notifier.status(
                    f"{status['state']}: in {status['input_rate_hz']:.0f} Hz, out {status['output_rate_hz']:.1f} Hz, "
                    f"latency p99 {status['latency_ms_p99']:.1f} ms, {status['subscribers']} subscriptions, {status['errors']} errors"
                )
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
        encoding = time.monotonic_ns()
        fields = pose_fields(frame, self.session, time.time_ns() - encoding)
        fields["t_publish_ns"] = time.time_ns()
        message = wire.encode(self.publisher.subject, "pose", fields)
        sending = time.monotonic_ns()
        self.publisher.send_frames(message)
        sent = time.monotonic_ns()
        self.latency_ms.add((sent - frame.capture_ns) / 1e6)
        self.inference_ms.add(frame.inference_ns / 1e6)
        # A silence's last frame is closed by the loop, not by a sample: no queue.
        woke = max(self._woke_ns, frame.capture_ns)
        for stage, ns in (("queue", woke - frame.capture_ns), ("decimate", frame.made_ns - woke), ("inference", frame.inference_ns),
                          ("encode", sending - encoding), ("send", sent - sending)):
            self.stage_ms[stage].add(max(ns, 0) / 1e6)
        if self.config.publish.imu:
            self.publisher.send("imu", imu_fields(frame))
        if self.vmc is not None:
            pose = frame.pose
            self.vmc.send(pose.rotations, pose.root_position, pose.heading, not frame.flags & FLAG_NO_SAMPLES)
        self.frames += 1

    def status(self) -> dict[str, Any]:
        """The ``status`` message's fields now (the rates are those of the last interval)."""
        rates = self._rates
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
            "stage_ms_p50": {stage: round(p.summary()[0], 3) for stage, p in self.stage_ms.items()},
            "stage_ms_p99": {stage: round(p.summary()[1], 3) for stage, p in self.stage_ms.items()},
            "subscribers": self.publisher.subscriptions,
            "last_error": self.sensor.last_error or "",
            "vmc_send_errors": self.vmc.send_errors if self.vmc is not None else 0,
            **{f"clock_{k}": v for k, v in self.sensor.clock_health.items()},
            **self._recording_status(),
        }

    def close(self) -> None:
        """Stop the sensor, publish a last ``status`` (state ``stopped``) and close
        the socket (idempotent)."""
        self.notifier.stopping()
        if self.sensor is not None:
            if not self.sensor.stop(timeout=0.8):
                log.warning("sensor thread did not stop within 0.8 s")
            if self.publisher is not None:
                self.publisher.send("status", dict(self.status(), state="stopped"))
            self.sensor = None
        if self.publisher is not None:
            self.publisher.close()
            self.publisher = None
        if self.control is not None:
            self.control.close()
            self.control = None
        if self.vmc is not None:
            self.vmc.close()
            self.vmc = None
        if self._authenticator is not None:
            self._authenticator.stop()
            self._authenticator = None
        if self.recording is not None:
            self.stop_recording()  # the end record and a last fsync: the file is complete

    # --- recording of the raw samples (daemon/recording.py; replayed by gaitcast replay) ---

    def start_recording(self) -> str:
        """Record every sample the pipeline gets from now on (and its silence
        flushes) to a new file ``<record.directory>/<subject>-<UTC
        yyyymmddThhmmssZ>-<session>.gcr``; returns its path (the current one if a
        recording is running already).

        Raises
        ------
        RecordingError
            The folder or the file cannot be created (``status.recording_error``
            says so too); the daemon goes on publishing.
        """
        import dataclasses

        rec = self.recording
        if rec is not None and rec.active:
            return rec.path
        if rec is not None:
            rec.close()
        cfg = self.config
        mono, wall = clock_anchor()
        folder = cfg.record.directory
        path = os.path.join(folder, recording_name(cfg.subject, self.session, wall))
        for n in range(2, 100):  # a second recording within the same second
            if not os.path.exists(path):
                break
            path = os.path.join(folder, recording_name(cfg.subject, f"{self.session}-{n}", wall))
        pipe = self.pipeline
        header = make_header(
            cfg.subject, self.session, sensor_url=cfg.sensor.url, rate_hz=cfg.sensor.rate_hz,
            sensor_info=self.sensor.info if self.sensor is not None else None,
            model={
                "path": self.model_spec if self.model_spec == "default" else os.path.abspath(self.model_spec),
                "id": self.publisher.meta.get("model_id", "") if self.publisher is not None else "",
                "hash": self.model.sha256 if self.model is not None else "",
            },
            runtime=dataclasses.asdict(cfg.runtime),
            publish={"imu": cfg.publish.imu, "meta_interval_s": cfg.publish.meta_interval_s},
            wall_ns=wall, mono_ns=mono, daemon_version=__version__, host=socket.gethostname(),
            silence_flush_s=MAX_GAP_S, fsync_interval_s=cfg.record.fsync_interval_s,
            # 0 and 0: the recording starts with the pipeline, so replay reproduces every frame.
            live_seq_at_start=pipe.seq if pipe is not None else 0, live_epoch_at_start=pipe.epoch if pipe is not None else 0,
        )
        try:
            self.recording = RecordingWriter(path, header, cfg.record.fsync_interval_s)
        except RecordingError as e:
            self.recording, self.recording_error = None, str(e)
            log.error("%s; the daemon goes on publishing", e)
            raise
        self.recording_error = ""
        log.info("recording raw samples to %s (fsync every %g s)", path, cfg.record.fsync_interval_s)
        return path

    def stop_recording(self) -> dict[str, Any]:
        """Close the recording (end record, fsync); returns ``path``, ``samples``,
        ``bytes``, ``complete`` and ``error`` (``path`` "" if none was running)."""
        rec, self.recording = self.recording, None
        if rec is None:
            return {"path": "", "samples": 0, "bytes": 0, "complete": False, "error": self.recording_error}
        summary = rec.close()
        if rec.error:
            self.recording_error = rec.error  # why it stopped stays visible in status
        log.info("recording %s closed: %d samples, %d bytes%s", rec.path, rec.samples, rec.bytes, f" ({rec.error})" if rec.error else "")
        return {k: summary[k] for k in ("path", "samples", "bytes", "complete", "error")}

    def _record_from_start(self) -> None:
        """``[record] enabled``: start recording with the daemon; a failure is logged
        and shown in ``status``, not fatal."""
        try:
            self.start_recording()
        except RecordingError:
            pass

    def _record(self, samples: list) -> None:
        """Append the batch just read (and sync when due); never raises."""
        rec = self.recording
        if rec is not None and rec.active:
            self._guarded("recording samples", lambda: rec.write(samples, self.sensor.info if self.sensor is not None else None))

    def _record_flush(self, now_ns: int) -> None:
        """Record a silence flush of the pipeline at ``now_ns``; never raises."""
        rec = self.recording
        if rec is not None and rec.active:
            self._guarded("recording a flush", lambda: rec.write_flush(now_ns))

    def _record_re_anchor(self, position: np.ndarray, heading: float) -> None:
        """Record a heading reset (``Pipeline.re_anchor``), to be called just before
        it; never raises."""
        rec = self.recording
        if rec is not None and rec.active:
            self._guarded("recording a heading reset", lambda: rec.write_re_anchor(position, heading))

    def _recording_status(self) -> dict[str, Any]:
        """The ``status`` fields of the recording."""
        rec = self.recording
        return {
            "recording": rec is not None and rec.active,
            "recording_path": rec.path if rec is not None else "",
            "recorded_samples": rec.samples if rec is not None else 0,
            "recording_error": (rec.error if rec is not None else "") or self.recording_error,
        }
