"""Sensor time: unwrapping the 3-Space's u32 microsecond timestamp, rejecting
corrupted ones, and mapping sensor time onto the host's monotonic clock.

The response header is not covered by the checksum, so a corrupted byte in a
timestamp arrives looking valid. :class:`SensorTimeline` accepts a timestamp when it
moves forward by at most ``max_step`` from the last accepted one; anything else is
rejected and counted. If several rejected timestamps in a row agree with each other
(the sensor's clock really jumped: reset with 0x5F, or a replug), the timeline
re-anchors on them and continues, so the output never goes backwards.

:class:`HostClockMap` estimates ``host = sensor + offset(t)``: the offset is the
lower envelope of (host receive time - sensor time) (the packets that waited least
in buffers), taken per one-second window, and a least-squares line through the last
windows' minima tracks the drift between the two oscillators.
"""

from __future__ import annotations

from collections import deque

import numpy as np

U32 = 1 << 32


class SensorTimeline:
    """Unwrapped, validated, monotonic sensor time in seconds.

    Parameters
    ----------
    interval : float
        Nominal seconds between samples (for gap counting).
    max_step : float
        Largest forward step accepted without confirmation, seconds.
    confirm : int
        Consecutive mutually consistent rejected timestamps that re-anchor the
        timeline.

    Attributes
    ----------
    rejected : int
        Corrupt timestamps: rejected ones, and accepted ones found out afterwards
        (a forward jump the next timestamps contradict).
    reanchors : int
        Times the timeline re-anchored on a new time base.
    wraps : int
        Times the u32 counter wrapped.
    duplicates : int
        Timestamps equal to the previous one (dropped, not counted as corrupt).
    gaps : int
        Samples missing by the nominal interval: never received, or received but
        dropped because their time fell behind a corrupt timestamp already emitted.
    """

    def __init__(self, interval: float, max_step: float = 0.25, confirm: int = 3) -> None:
        self.interval = interval
        self.interval_us = max(1, int(round(interval * 1e6)))
        self.max_step_us = int(max_step * 1e6)
        self.confirm = confirm
        self.rejected = self.duplicates = self.reanchors = self.wraps = self.gaps = 0
        self._last_raw: int | None = None  # the last accepted raw timestamp
        self._time_us = 0  # its unwrapped time
        self._previous: tuple[int, int, int, bool] | None = None  # (raw, time, gaps, wrapped) before it
        self._out_us: int | None = None  # the last time handed out: output never goes back
        self._resume_gap_us: int | None = None  # set by restart(): the next sample starts a new base
        self._candidates: list[int] = []

    def _step(self, raw: int, reference: int) -> int:
        """Signed microseconds from ``reference`` to ``raw`` on the u32 circle."""
        d = (raw - reference) % U32
        return d - U32 if d >= U32 // 2 else d

    def _missing(self, step_us: int) -> int:
        """Samples missing in a step. A quarter interval of slack: sensors stamp the
        latest filter-loop time, so steps jitter (5 ms streaming off a 250 Hz filter
        gives 4 and 8 ms steps, none missing)."""
        return max(0, int(step_us / self.interval_us + 0.25) - 1)

    def _emit(self) -> float | None:
        if self._out_us is not None and self._time_us <= self._out_us:
            self.gaps += 1  # a good sample behind an emitted corrupt one: dropped
            return None
        self._out_us = self._time_us
        return self._time_us / 1e6

    def accept(self, raw: int) -> float | None:
        """Sensor time in seconds for timestamp ``raw``, or None if dropped."""
        if self._last_raw is None:
            self._last_raw, self._previous = raw, None
            if self._out_us is None:
                self._time_us = raw
            elif self._resume_gap_us is not None:
                self.gaps += self._missing(self._resume_gap_us)
                self._time_us = self._out_us + self._resume_gap_us
                self._resume_gap_us = None
            return self._emit()
        step = self._step(raw, self._last_raw)
        if step == 0:
            self.duplicates += 1  # the same filter sample streamed twice: not corrupt
            return None
        if 0 < step <= self.max_step_us:
            self._advance(raw, step)
            return self._emit()
        if self._previous is not None and step < 0:
            prev_raw, prev_time, prev_gaps, prev_wrapped = self._previous
            back = self._step(raw, prev_raw)
            if 0 < back <= self.max_step_us:
                # The last accepted timestamp jumped ahead and this one contradicts it:
                # it was corrupt. Undo it and continue from the one before.
                self.rejected += 1
                self.gaps -= prev_gaps
                self.wraps -= int(prev_wrapped)
                self._last_raw, self._time_us, self._previous = prev_raw, prev_time, None
                if self._advance(raw, back):
                    self.gaps -= 1  # the corrupt sample filled one of the skipped slots
                return self._emit()
        if self._candidates and 0 < self._step(raw, self._candidates[-1]) <= self.max_step_us:
            self._candidates.append(raw)
        else:
            self._candidates = [raw]
        if len(self._candidates) >= self.confirm:
            # A real jump (the clock was set, the sensor rebooted): continue one
            # interval after the last accepted sample.
            self.reanchors += 1
            self._previous = None
            self._last_raw = raw
            self._time_us += self.interval_us
            self._candidates.clear()
            return self._emit()
        self.rejected += 1
        return None

    def _advance(self, raw: int, step: int) -> int:
        """Move to ``raw``; returns the samples counted missing in between."""
        wrapped = raw < self._last_raw
        self.wraps += int(wrapped)
        missing = self._missing(step)
        self.gaps += missing
        self._previous = (self._last_raw, self._time_us, missing, wrapped)
        self._last_raw = raw
        self._time_us += step
        self._candidates.clear()
        return missing

    def restart(self, gap_s: float) -> None:
        """After a reconnect: the next timestamp starts a new base, ``gap_s`` (host
        seconds since the last sample) after the last sample handed out. Calling it
        again before a sample arrives replaces the gap (it is measured from that last
        sample each time)."""
        if self._out_us is not None:
            self._resume_gap_us = max(self.interval_us, int(round(gap_s * 1e6)))
            self._last_raw = None
        self._candidates.clear()


class HostClockMap:
    """Maps sensor seconds to host monotonic nanoseconds, tracking drift.

    Parameters
    ----------
    window : float
        Seconds per lower-envelope window.
    history : int
        Windows kept for the drift fit.
    """

    def __init__(self, window: float = 1.0, history: int = 30) -> None:
        self.window = window
        self.history = history
        self._last_out = -np.inf  # kept across resets: mapped time never goes back
        self.reset()

    def reset(self) -> None:
        """Forget everything (a new sensor session)."""
        self._mins: deque[tuple[float, float]] = deque(maxlen=self.history)  # (sensor s, offset ns)
        self._window_start: float | None = None
        self._window_min = np.inf
        self._fit: tuple[float, float] | None = None  # offset ns = a + b * sensor s

    @property
    def drift_ppm(self) -> float:
        """Sensor clock drift against the host, parts per million (0 until known)."""
        return 0.0 if self._fit is None else self._fit[1] / 1e3

    def update(self, sensor_s: float, host_ns: int) -> int:
        """Add one observation; return the host time (ns) mapped for ``sensor_s``."""
        offset = host_ns - sensor_s * 1e9
        if self._window_start is None:
            self._window_start = sensor_s
        if sensor_s - self._window_start >= self.window:
            self._mins.append((self._window_start, self._window_min))
            self._window_start, self._window_min = sensor_s, np.inf
            if len(self._mins) >= 3:
                t = np.array([m[0] for m in self._mins])
                o = np.array([m[1] for m in self._mins])
                b, a = np.polyfit(t - t[-1], o, 1)
                self._fit = (a - b * t[-1], b)
        self._window_min = min(self._window_min, offset)
        if self._fit is not None:
            a, b = self._fit
            estimate = a + b * sensor_s
            # Never map later than a sample was received.
            estimate = min(estimate, offset)
        else:
            estimate = min(self._window_min, min((m[1] for m in self._mins), default=np.inf))
        mapped = sensor_s * 1e9 + estimate
        mapped = max(mapped, self._last_out + 1)
        self._last_out = mapped
        return int(mapped)
