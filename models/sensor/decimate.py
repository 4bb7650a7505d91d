"""Timestamp-binned decimation from the sensor's native rate to the 30 Hz frame rate.

Bins come from timestamps, not sample counts, so any native rate works (200 Hz,
1 kHz, 117 Hz) and a dropped sample shortens one bin instead of shifting every later
frame. Frame ``k`` is labelled ``origin + k / rate`` and averages the samples in
``[origin + (k - 1/2) / rate, origin + (k + 1/2) / rate)``: centred on the label, so a
30 Hz mocap frame and the IMU frame with the same label describe the same instant.

A bin's mean is a poor anti-alias filter on its own (a boxcar passes much of what
lies above 15 Hz), so a model may also ask for a causal Butterworth low-pass at the
native rate before the bins (:class:`LowPass`; ``ImuFeatureConfig.anti_alias_hz``).
It is there for two reasons: a real shin sensor at 200 Hz carries heel-strike
content up to tens of Hz that a 30 Hz frame would alias, and motion capture carries
marker noise that double differentiation turns into "acceleration" (a third of
the virtual accelerometer's variance lies above 8 Hz in both corpora here:
``benchmarks/imu_spectra.py``). Filtering both paths the same way gives the model
one band to learn from, whatever the source.

Training (a whole take at once) and the daemon (a few samples at a time) both use
:class:`Decimator`; feeding it in one piece or sample by sample gives the same
frames, filter included. The filter is designed here, not by ``scipy.signal``
(whose import costs a daemon about 40 MB of private memory and a second of
start-up); the tests check the design against scipy's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit


def butter_lowpass_sos(order: int, cutoff: float, rate: float) -> np.ndarray:
    """A digital Butterworth low-pass as second-order sections, shape
    (ceil(order / 2), 6) (``b0 b1 b2 a0 a1 a2``, ``a0 == 1``): the analog
    prototype's poles taken through the bilinear transform with the cutoff
    pre-warped, the pairs of poles nearest the unit circle last: the filter of
    ``scipy.signal.butter(order, cutoff, fs=rate, output="sos")``, with the same
    sections where scipy pairs the zeros as here (order 2 always; it pairs them
    otherwise for odd orders with a cutoff near ``rate / 2``).

    Parameters
    ----------
    order : int
        At least 1.
    cutoff : float
        -3 dB frequency, Hz, in ``(0, rate / 2)``.
    rate : float
        Sample rate, Hz.
    """
    k = np.tan(np.pi * cutoff / rate)
    # The prototype's poles in the left half plane: pairs with damping 2 zeta =
    # 2 sin(pi (2m + 1) / (2 order)), and a real pole if the order is odd. Through
    # the bilinear transform each pair becomes a denominator below; every zero lies
    # at z = -1. As scipy does: the real pole shares a section with two zeros and the
    # last pair gets the one left over, and the whole gain sits in the first section.
    a = []
    if order % 2:
        a.append([1.0, (k - 1.0) / (k + 1.0), 0.0])
    for m in reversed(range(order // 2)):  # the least damped pair (nearest the unit circle) last
        two_zeta = 2.0 * np.sin(np.pi * (2 * m + 1) / (2 * order))
        norm = 1.0 / (1.0 + two_zeta * k + k * k)
        a.append([1.0, 2.0 * (k * k - 1.0) * norm, (1.0 - two_zeta * k + k * k) * norm])
    b = [[1.0, 2.0, 1.0] for _ in a]
    if order % 2:
        b[-1] = [1.0, 1.0, 0.0]
    sos = np.hstack([np.array(b), np.array(a)])
    sos[0, :3] /= np.prod(sos[:, :3].sum(axis=1) / sos[:, 3:].sum(axis=1))  # unit gain at 0 Hz
    return sos


def sos_steady_state(sos: np.ndarray) -> np.ndarray:
    """The sections' delay lines after a unit step has settled, shape (S, 2) (the
    transposed direct form II states of :func:`sos_filter`; ``scipy.signal.sosfilt_zi``)."""
    out = np.empty((len(sos), 2))
    scale = 1.0  # the step as it reaches each section: the gains before it
    for s, (b0, b1, b2, _, a1, a2) in enumerate(sos):
        gain = (b0 + b1 + b2) / (1.0 + a1 + a2)
        out[s] = scale * (gain - b0), scale * (b2 - a2 * gain)
        scale *= gain
    return out


@njit(cache=True)
def sos_filter(sos: np.ndarray, state: np.ndarray, x: np.ndarray) -> None:
    """Second-order sections in place over ``x`` (transposed direct form II, as
    ``scipy.signal.sosfilt``).

    Parameters
    ----------
    sos : ndarray, shape (S, 6)
        ``b0 b1 b2 a0 a1 a2`` per section, ``a0 == 1``.
    state : ndarray, shape (S, 2, C)
        The sections' delay lines per channel, updated.
    x : ndarray, shape (n, C)
        Samples in time order, overwritten with the filtered ones.
    """
    for i in range(x.shape[0]):
        for c in range(x.shape[1]):
            v = x[i, c]
            for s in range(sos.shape[0]):
                y = sos[s, 0] * v + state[s, 0, c]
                state[s, 0, c] = sos[s, 1] * v - sos[s, 4] * y + state[s, 1, c]
                state[s, 1, c] = sos[s, 2] * v - sos[s, 5] * y
                v = y
            x[i, c] = v


class LowPass:
    """Causal Butterworth low-pass of ``channels`` values per sample.

    It starts (and restarts after :meth:`reset`) in the steady state of its first
    sample, so a constant such as gravity passes without a transient.

    Parameters
    ----------
    channels : int
    rate : float
        Sample rate the filter is designed for, Hz.
    cutoff : float
        -3 dB frequency, Hz; below ``rate / 2``.
    order : int
        Filter order (the group delay at low frequencies is about
        ``1.41 / (2 pi cutoff)`` seconds for order 2: 28 ms at 8 Hz).
    """

    def __init__(self, channels: int, rate: float, cutoff: float, order: int = 2) -> None:
        if not 0 < cutoff < rate / 2:
            raise ValueError(f"an anti-alias cutoff of {cutoff:g} Hz needs a sample rate above {2 * cutoff:g} Hz, got {rate:g}")
        self.sos = butter_lowpass_sos(order, cutoff, rate)
        self._steady = sos_steady_state(self.sos)[:, :, None]  # (S, 2, 1): the state a unit step settles to
        self.state = np.zeros((len(self.sos), 2, channels))
        self._primed = False

    def reset(self) -> None:
        """Forget the past: the next sample starts the filter afresh."""
        self._primed = False

    def warm_up(self) -> None:
        """Compile (or load) the kernel now, not on the first sample; the state is untouched."""
        sos_filter(self.sos, self.state.copy(), np.zeros((1, self.state.shape[2])))

    def apply(self, x: np.ndarray) -> np.ndarray:
        """Filter ``x`` (n, channels), float64 and C-contiguous, in place; return it."""
        if len(x) == 0:
            return x
        if not self._primed:
            np.multiply(self._steady, x[0], out=self.state)
            self._primed = True
        sos_filter(self.sos, self.state, x)
        return x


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
    prefilter : LowPass, optional
        Applied to the samples kept, in order, before they are binned; restarted at
        each discontinuity. A shorter gap it runs through: its memory of the samples
        before it (about 30 ms at 8 Hz) fades within the first frame or two after.

    Attributes
    ----------
    late : int
        Samples dropped because their time fell before the bin already open
        (a timestamp that went backwards by less than a frame).
    discontinuities : int
        Jumps larger than ``max_gap``.
    """

    def __init__(
        self, channels: int, rate: float = 30.0, origin: float | None = None, max_gap: float = 10.0, prefilter: LowPass | None = None
    ) -> None:
        if not rate > 0:
            raise ValueError("rate must be positive")
        if prefilter is not None and prefilter.state.shape[2] != channels:
            raise ValueError(f"a prefilter of {prefilter.state.shape[2]} channels for {channels}")
        self.channels = channels
        self.prefilter = prefilter
        self._one = np.zeros((1, channels))  # the filtered copy of a single sample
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
        return self._push_general(t, x)

    def _push_general(self, t: np.ndarray, x: np.ndarray) -> Frames:
        """:meth:`push`'s path for several samples or a discontinuity (``origin`` set)."""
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

    def push_sample(self, t: float, x: np.ndarray) -> Frames:
        """:meth:`push` of one sample, ``t`` seconds and ``x`` (channels,): the
        daemon's case, without the general path's array work unless the sample
        starts the stream or follows a discontinuity (the same frames)."""
        if self.origin is None:
            return self.push(np.array([t]), x)
        one = self._push_one(t, x)
        return one if one is not None else self._push_general(np.array([t]), np.asarray(x, dtype=np.float64).reshape(1, self.channels))

    def _push_one(self, t: float, x: np.ndarray) -> Frames | None:
        """The daemon's case, one sample, without the array work of the general
        path (same result); None for a discontinuity (the general path handles it)."""
        if self._last_t is not None and not -1.0 / self.rate <= t - self._last_t <= self.max_gap:
            return None
        k = math.floor((t - self.origin) * self.rate + 0.5)
        if self._k is not None and k < self._k:
            self.late += 1
            return self._empty
        self._last_t = t
        if self.prefilter is not None:
            self._one[0] = x
            x = self.prefilter.apply(self._one)[0]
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
        if self.prefilter is not None:
            self.prefilter.reset()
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
        k, x, t = k[keep], x[keep], t[keep]  # copies: the caller's samples stay as they were
        if len(k) == 0:
            return Frames.concatenate([], self.channels)
        if self.prefilter is not None:
            self.prefilter.apply(x)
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


def decimate(
    t: np.ndarray, x: np.ndarray, rate: float = 30.0, origin: float | None = None, max_gap: float = 10.0, prefilter: LowPass | None = None
) -> Frames:
    """Decimate a whole recording at once (a :class:`Decimator` fed and flushed)."""
    x = np.asarray(x, dtype=np.float64)
    d = Decimator(x.shape[1], rate, origin, max_gap, prefilter)
    return Frames.concatenate([d.push(t, x), d.flush()], x.shape[1])
