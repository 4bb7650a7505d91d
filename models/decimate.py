"""Timestamp-binned decimation from the sensor's native rate to the 30 Hz frame rate.

Bins come from timestamps, not sample counts, so any native rate works (200 Hz,
1 kHz, 117 Hz) and a dropped sample shortens one bin instead of shifting every later
frame. Frame ``k`` is labelled ``origin + k / rate`` and averages the samples in
``[origin + (k - 1/2) / rate, origin + (k + 1/2) / rate)``: centred on the label, so a
30 Hz mocap frame and the IMU frame with the same label describe the same instant.

Training (a whole take at once) and the daemon (a few samples at a time) both use
:class:`Decimator`; feeding it in one piece or sample by sample gives the same
frames.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Frames:
    """Decimated frames.

    Attributes
    ----------
    index : ndarray of int, shape (M,)
        Frame numbers ``k``.
    times : ndarray, shape (M,)
        Frame labels ``origin + k / rate``, seconds.
    values : ndarray, shape (M, C)
        Mean of the samples in each bin. A bin with no samples repeats the previous
        frame's values and has ``counts == 0``.
    counts : ndarray of int, shape (M,)
        Samples averaged into each frame.
    """

    index: np.ndarray
    times: np.ndarray
    values: np.ndarray
    counts: np.ndarray

    def __len__(self) -> int:
        return len(self.index)

    @staticmethod
    def concatenate(parts: list[Frames], channels: int) -> Frames:
        """All ``parts`` in order as one :class:`Frames`."""
        if not parts:
            return Frames(np.zeros(0, np.int64), np.zeros(0), np.zeros((0, channels)), np.zeros(0, np.int64))
        return Frames(*(np.concatenate([getattr(p, a) for p in parts]) for a in ("index", "times", "values", "counts")))


class Decimator:
    """Streaming, timestamp-binned mean of ``channels`` values per sample.

    Parameters
    ----------
    channels : int
        Values per sample.
    rate : float
        Output frame rate, Hz.
    origin : float, optional
        Time of frame 0, seconds; the first sample's time when omitted.
    max_gap : float
        A forward jump in sample time larger than this (seconds), or a backward one
        larger than a frame, is a discontinuity, not a gap: the open bin is closed
        and the bins restart at the new time with the next frame number, instead of
        emitting thousands of empty frames (or dropping every later sample as late).

    Attributes
    ----------
    late : int
        Samples dropped because their time fell before the bin already open
        (a timestamp that went backwards by less than a frame).
    discontinuities : int
        Jumps larger than ``max_gap``.
    """

    def __init__(self, channels: int, rate: float = 30.0, origin: float | None = None, max_gap: float = 10.0) -> None:
        if not rate > 0:
            raise ValueError("rate must be positive")
        self.channels = channels
        self.rate = float(rate)
        self.origin = origin
        self.max_gap = max_gap
        self.late = 0
        self.discontinuities = 0
        self._k: int | None = None  # index of the open bin
        self._sum = np.zeros(channels)
        self._n = 0
        self._last_t: float | None = None
        self._next_index = 0  # first frame number after a discontinuity
        self._empty = Frames.concatenate([], channels)  # returned when nothing closed (read-only by convention)

    @property
    def bin_end(self) -> float | None:
        """Where the open bin ends, seconds: the first sample at or after this time
        closes it (None while no bin is open)."""
        if self._k is None or self.origin is None:
            return None
        return self.origin + (self._k + 0.5) / self.rate

    def _bin(self, t: np.ndarray) -> np.ndarray:
        return np.floor((t - self.origin) * self.rate + 0.5).astype(np.int64)

    def push(self, t: np.ndarray, x: np.ndarray) -> Frames:
        """Add samples; return the frames their arrival completed.

        Parameters
        ----------
        t : ndarray, shape (n,)
            Sample times, seconds, non-decreasing (earlier ones are dropped as late).
        x : ndarray, shape (n, channels)

        Returns
        -------
        Frames
            Every bin closed by these samples, including empty ones in a gap.
        """
        t = np.atleast_1d(np.asarray(t, dtype=np.float64))
        x = np.asarray(x, dtype=np.float64).reshape(len(t), self.channels)
        if len(t) == 0:
            return self._empty
        if self.origin is None:
            self.origin = float(t[0])
        if len(t) == 1:
            one = self._push_one(float(t[0]), x[0])
            if one is not None:
                return one
        previous = np.concatenate(([t[0] if self._last_t is None else self._last_t], t[:-1]))
        step = t - previous
        jumps = np.flatnonzero((step > self.max_gap) | (step < -1.0 / self.rate))
        if len(jumps) == 0:
            return self._push_continuous(t, x)
        out, start = [], 0
        for j in jumps:
            out.append(self._push_continuous(t[start:j], x[start:j]))
            out.append(self._restart(float(t[j])))
            start = j
        out.append(self._push_continuous(t[start:], x[start:]))
        return Frames.concatenate(out, self.channels)

    def _push_one(self, t: float, x: np.ndarray) -> Frames | None:
        """The daemon's case, one sample, without the array work of the general
        path (same result); None for a discontinuity (the general path handles it)."""
        if self._last_t is not None and not -1.0 / self.rate <= t - self._last_t <= self.max_gap:
            return None
        k = int(np.floor((t - self.origin) * self.rate + 0.5))
        if self._k is not None and k < self._k:
            self.late += 1
            return self._empty
        self._last_t = t
        if self._k is None or k == self._k:
            if self._k is None:
                self._k = k
            self._sum += x
            self._n += 1
            return self._empty
        out = self._close(k)
        self._k, self._sum, self._n = k, x.copy(), 1
        return out

    def _restart(self, t: float) -> Frames:
        """A discontinuity at ``t``: close the open bin, put the next frame number at ``t``."""
        self.discontinuities += 1
        closed = self.flush()
        next_index = int(closed.index[-1]) + 1 if len(closed) else self._next_index
        self.origin = t - next_index / self.rate
        self._last_t = t
        return closed

    def _push_continuous(self, t: np.ndarray, x: np.ndarray) -> Frames:
        if len(t) == 0:
            return Frames.concatenate([], self.channels)
        k = self._bin(t)
        floor = np.maximum.accumulate(np.concatenate(([self._k if self._k is not None else k[0]], k)))[:-1]
        keep = k >= floor
        self.late += int(np.count_nonzero(~keep))
        k, x, t = k[keep], x[keep], t[keep]
        if len(k) == 0:
            return Frames.concatenate([], self.channels)
        self._last_t = float(t[-1])
        if self._k is None:
            self._k = int(k[0])
        starts = np.flatnonzero(np.diff(k, prepend=k[0] - 1))
        sums = np.add.reduceat(x, starts, axis=0)
        counts = np.diff(np.append(starts, len(k)))
        out = []
        for b, s, n in zip(k[starts], sums, counts):
            if b == self._k:
                self._sum += s
                self._n += int(n)
                continue
            out.append(self._close(int(b)))
            self._k, self._sum, self._n = int(b), s.copy(), int(n)
        return Frames.concatenate(out, self.channels)

    def _close(self, next_bin: int) -> Frames:
        """Emit the open bin (never empty) and the empty bins up to ``next_bin``."""
        assert self._k is not None and self._n > 0
        index = np.arange(self._k, next_bin, dtype=np.int64)
        counts = np.zeros(len(index), dtype=np.int64)
        counts[0] = self._n
        values = np.tile(self._sum / self._n, (len(index), 1))
        return Frames(index, self.origin + index / self.rate, values, counts)

    def flush(self) -> Frames:
        """Close the open bin (end of a take) and return it."""
        if self._k is None:
            return Frames.concatenate([], self.channels)
        frame = self._close(self._k + 1)
        self._next_index = self._k + 1
        self._k, self._sum, self._n = None, np.zeros(self.channels), 0
        return frame


def decimate(t: np.ndarray, x: np.ndarray, rate: float = 30.0, origin: float | None = None, max_gap: float = 10.0) -> Frames:
    """Decimate a whole recording at once (a :class:`Decimator` fed and flushed)."""
    x = np.asarray(x, dtype=np.float64)
    d = Decimator(x.shape[1], rate, origin, max_gap)
    return Frames.concatenate([d.push(t, x), d.flush()], x.shape[1])
