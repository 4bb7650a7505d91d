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
in buffers), taken per one-second window robustly (a low rank, not the minimum,
and without the samples the timeline found corrupt after handing them out),
and the lower support line of the last windows tracks the drift between the two
oscillators, unmoved by corrupted timestamps, drops, duplicates, a backlog and a
sensor's filter-tick stamping.
"""

from __future__ import annotations

from bisect import insort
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
    retracted : int
        Of the ``rejected``, those found out after being handed out as the last
        sample (the host-clock map takes them back: :meth:`HostClockMap.retract`).
    gaps : int
        Samples missing by the nominal interval: never received, or received but
        dropped because their time fell behind a corrupt timestamp already emitted.
    """

    def __init__(self, interval: float, max_step: float = 0.25, confirm: int = 3) -> None:
        self.interval = interval
        self.interval_us = max(1, int(round(interval * 1e6)))
        self.max_step_us = int(max_step * 1e6)
        self.confirm = confirm
        self.rejected = self.duplicates = self.reanchors = self.wraps = self.gaps = self.retracted = 0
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
                self.retracted += int(self._out_us == self._time_us)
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
    """Maps sensor seconds to host monotonic nanoseconds, tracking drift, robust
    to the faults of a real serial line.

    The offset ``host - sensor`` of a packet is its transport delay plus the clock
    offset: its lower envelope is the clock offset. Per window of ``window``
    seconds the envelope is taken as the ``k``-th smallest offset, not the
    smallest: a timestamp corrupted forward (the header has no checksum, and a
    jump of up to ``max_step`` looks plausible until the next packets contradict
    it) gives an offset too small by up to 0.25 s, and one such packet would drag
    a plain minimum with it. Windows more than ``outlier_ms`` below a Theil-Sen
    line through the last ``history`` windows (the median of the pairwise
    slopes) are left out and counted; the map is the lower support line of the
    rest (:func:`lower_support_line`), which windows spoiled upwards (a backlog
    read at connect, a stall) cannot move either.

    Parameters
    ----------
    window : float
        Seconds per lower-envelope window.
    history : int
        Windows kept for the drift fit.
    k : int
        Rank of the offset taken as a window's envelope (with at least ``2k``
        packets in the window; fewer: the smallest).
    outlier_ms : float
        A window this far below the Theil-Sen line is an outlier (left out, counted
        in ``outliers``); more than a filter period (4 ms at 250 Hz).
    """

    def __init__(self, window: float = 1.0, history: int = 30, k: int = 4, outlier_ms: float = 5.0) -> None:
        self.window = window
        self.history = history
        self.k = k
        self.outlier_ns = outlier_ms * 1e6
        self._last_out = -np.inf  # kept across resets: mapped time never goes back
        self.reset()

    def reset(self) -> None:
        """Forget everything (a new sensor session)."""
        self._envelope: deque[tuple[float, float]] = deque(maxlen=self.history)  # (sensor s, offset ns)
        self._window_start: float | None = None
        self._smallest: list[float] = []  # the window's k smallest offsets, sorted
        self._count = 0
        self._fit: tuple[float, float] | None = None  # offset ns = a + b * sensor s
        self._pending: tuple[float, float] | None = None  # the last observation, until the next confirms it
        self.retracted = 0
        """Observations taken back (:meth:`retract`) since the reset."""
        self.outliers = 0
        """Windows left out of the current fit (spoiled below the rest)."""
        self.residual_us = 0.0
        """Median height of the windows above the fitted line, microseconds."""

    @property
    def drift_ppm(self) -> float:
        """How fast the sensor's clock runs against the host's, parts per million
        (positive: fast, as the emulator's ``--drift-ppm``); 0 until known."""
        return 0.0 if self._fit is None else -self._fit[1] / 1e3

    def earliest_ns(self, sensor_s: float) -> float | None:
        """The host time (ns) before which a packet stamped ``sensor_s`` cannot
        arrive (the fitted envelope), or None while the fit is not known."""
        if self._fit is None:
            return None
        a, b = self._fit
        return sensor_s * 1e9 + a + b * sensor_s

    @property
    def windows(self) -> int:
        """Windows in the fit (the estimate is known from 3)."""
        return len(self._envelope)

    def update(self, sensor_s: float, host_ns: int) -> int:
        """Add one observation; return the host time (ns) mapped for ``sensor_s``.

        The observation joins the envelope when the next one arrives, unless
        :meth:`retract` takes it back first."""
        self._commit()
        offset = host_ns - sensor_s * 1e9
        if self._fit is not None:
            a, b = self._fit
            estimate = min(a + b * sensor_s, offset)  # never later than the packet arrived
        else:
            estimate = min(offset, self._smallest[0] if self._smallest else np.inf, min((m[1] for m in self._envelope), default=np.inf))
        self._pending = (sensor_s, offset)
        mapped = max(sensor_s * 1e9 + estimate, self._last_out + 1)
        self._last_out = mapped
        return int(mapped)

    def retract(self) -> None:
        """The last observation was corrupt (its timestamp jumped ahead, as the next
        contradicts): keep it out of the envelope. A timestamp corrupted forward
        gives an offset too small by up to the timeline's ``max_step``, and a window holding
        ``k`` of them would pull the line down with it."""
        if self._pending is not None:
            self._pending = None
            self.retracted += 1

    def _commit(self) -> None:
        """The pending observation into its window's envelope."""
        if self._pending is None:
            return
        sensor_s, offset = self._pending
        self._pending = None
        if self._window_start is None:
            self._window_start = sensor_s
        if sensor_s - self._window_start >= self.window:
            self._close_window()
            self._window_start = sensor_s
        smallest = self._smallest
        if len(smallest) < self.k or offset < smallest[-1]:
            insort(smallest, offset)
            del smallest[self.k :]
        self._count += 1

    def _close_window(self) -> None:
        rank = self.k if self._count >= 2 * self.k else 1
        self._envelope.append((self._window_start, self._smallest[min(rank, len(self._smallest)) - 1]))
        self._smallest, self._count = [], 0
        if len(self._envelope) < 3:
            return
        t = np.array([m[0] for m in self._envelope])
        o = np.array([m[1] for m in self._envelope])
        t = t - t[-1]
        # Windows spoiled below the rest (more corrupt packets than k) are found by
        # a Theil-Sen line, which they cannot move much, and left out.
        i, j = np.triu_indices(len(t), 1)
        dt = t[j] - t[i]
        ok = dt > 0
        b = float(np.median((o[j] - o[i])[ok] / dt[ok]))
        a = float(np.median(o - b * t))
        keep = o - (a + b * t) > -self.outlier_ns
        self.outliers = int((~keep).sum())
        a, b = lower_support_line(t[keep], o[keep], b)
        self.residual_us = float(np.median(o[keep] - (a + b * t[keep])) / 1e3)
        self._fit = (a - b * self._envelope[-1][0], b)


def lower_support_line(t: np.ndarray, o: np.ndarray, slope: float) -> tuple[float, float]:
    """The line below every point ``(t, o)`` that is highest at their mean ``t``:
    the edge of their lower convex hull over that mean (``(a, b)``: ``o = a + b
    t``). The lower envelope of the windows is the clock offset plus the least
    transport delay; a sensor that stamps packets with its filter loop's last tick
    adds a sawtooth of up to one filter period above it (the stream's and the
    filter's phases slide past each other as the clocks drift), which a line
    through the middle of the points would follow, and this one does not. With one
    point, the line through it with ``slope``."""
    order = np.argsort(t, kind="stable")
    hull: list[int] = []
    for k in order:  # Andrew's monotone chain, lower half
        while len(hull) >= 2:
            p, q = hull[-2], hull[-1]
            if (t[q] - t[p]) * (o[k] - o[p]) - (o[q] - o[p]) * (t[k] - t[p]) <= 0:
                hull.pop()
            else:
                break
        hull.append(int(k))
    if len(hull) < 2:
        return float(o[hull[0]] - slope * t[hull[0]]), slope
    mean = float(t.mean())
    for p, q in zip(hull, hull[1:]):
        if t[q] >= mean:
            break
    b = float((o[q] - o[p]) / (t[q] - t[p]))
    return float(o[p] - b * t[p]), b


def sample_time(timeline: SensorTimeline, clock: HostClockMap, raw: int, receive_ns: int) -> tuple[float, int] | None:
    """One packet's timestamp through the timeline and the host-clock map.

    Parameters
    ----------
    timeline, clock
        The stream's timeline and map.
    raw : int
        The header's u32 timestamp, microseconds.
    receive_ns : int
        Host monotonic time the packet was read, nanoseconds.

    Returns
    -------
    (sensor seconds, host nanoseconds), or None for a dropped timestamp. When this
    timestamp shows that the sample handed out before it was corrupt, the map
    takes that one back first.
    """
    retracted = timeline.retracted
    t = timeline.accept(raw)
    if timeline.retracted != retracted:
        clock.retract()
    return None if t is None else (t, clock.update(t, receive_ns))
