"""The learned estimator at run time: a causal recurrent network, in numba.

A two-layer GRU reads the 30 Hz IMU features one frame at a time (standardised by
the training set's mean and spread) and a two-layer head turns its state into one
frame's pose: every canonical joint's rotation in the continuous 6-D
representation (Zhou et al. 2019: the first two columns of the rotation matrix,
made orthonormal), the root motion (delta, yaw rate, height), the foot contacts,
the sensor's yaw relative to the heading, a confidence, and the gait phase.
Training (:mod:`gaitcast.models.learning.network_training`, JAX) writes the weights into
the model file under ``net_*``; this module needs only numpy and numba.

GRU (the cuDNN/PyTorch convention, gates ordered r, z, n)::

    r = sigmoid(W_ir y + b_ir + W_hr h + b_hr)
    z = sigmoid(W_iz y + b_iz + W_hz h + b_hz)
    n = tanh(W_in y + b_in + r * (W_hn h + b_hn))
    h' = (1 - z) * n + z * h

The head is ``W_2 relu(W_1 [h_1] + b_1) + b_2``. The output's layout is
:class:`OutputLayout`. Each step writes into buffers allocated once; nothing is
allocated per frame.

A model file may carry several such networks, trained alike from different random
starts (an **ensemble**: ``net_*`` the first, ``net1_*``, ``net2_*``, ... the
others' weights; the standardisation and the familiarity's statistics are the
first's). Their raw outputs are averaged before they become a pose: on people
never seen (the selection split's), three gave 7.08 cm where each alone gave 7.24
to 7.63, with the jerk of the motion itself (129 m/s^3 against 172 to 177 alone;
``benchmarks/selection_split.py``, the README's "How good").

The confidence is the head's own estimate of how near the pose is, times a
**familiarity** when the model file carries the statistics of the top layer's
state on known motion (``net_novelty_*``, from training): the squared Mahalanobis
distance of ``h_1`` from the training states' mean (Lee et al. 2018: a network's
features, not its outputs, tell known inputs from unknown ones), turned into the
share of calibration frames (takes held out of training) lying further out; a
frame in the outer :data:`FAMILIAR_SHARE` of them, or beyond all of them, loses
confidence in proportion. A head trained to predict its own error has never seen
a motion unlike its training's, so on one it can be confidently wrong; the
distance cannot.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from gaitcast.errors import ModelError

PREFIX = "net_"
"""Model-file arrays of the network start with this."""
LAYERS = ("gru0", "gru1")
WEIGHTS = ("w_i", "w_h", "b_i", "b_h")
HEAD = ("head_w1", "head_b1", "head_w2", "head_b2")
NORMS = ("y_mean", "y_std", "out_mean", "out_std")
NOVELTY = ("novelty_mean", "novelty_whiten", "novelty_levels")
"""Optional arrays (models from 2026-12-20 on): the top layer's mean state (H,), a
whitening matrix (H, H) and the calibration distances' quantiles (L,), increasing."""
FAMILIAR_SHARE = 0.05
"""Frames further from the training states than all but this share of the
calibration frames lose confidence in proportion (fixed a priori: a 5 % tail)."""


@dataclass(frozen=True)
class OutputLayout:
    """Where each output of the network starts, for ``joints`` joints and ``phases`` phases.

    Columns: rotations (6 J), root delta (3), yaw delta (1), root height (1),
    contact logits (2), sensor yaw relative to the heading as (cos, sin) (2), the
    confidence logit (1), phase logits (P). The root-motion columns (delta, yaw
    delta, height) are standardised: ``out_mean + out_std * value``.
    """

    joints: int
    phases: int

    @property
    def rotations(self) -> int:
        return 0

    @property
    def root(self) -> int:
        return 6 * self.joints

    @property
    def contacts(self) -> int:
        return self.root + 5

    @property
    def sensor_yaw(self) -> int:
        return self.contacts + 2

    @property
    def confidence(self) -> int:
        return self.sensor_yaw + 2

    @property
    def phase(self) -> int:
        return self.confidence + 1

    @property
    def size(self) -> int:
        return self.phase + self.phases


def member_prefix(m: int) -> str:
    """The prefix of ensemble member ``m``'s weights: ``net_`` for the first, ``net1_``, ``net2_``, ... for the others."""
    return PREFIX if m == 0 else f"net{m}_"


def member_names(m: int) -> list[str]:
    """The model-file arrays of member ``m``'s weights (the GRU layers and the head)."""
    return [f"{member_prefix(m)}{layer}_{w}" for layer in LAYERS for w in WEIGHTS] + [member_prefix(m) + n for n in HEAD]


def array_names() -> list[str]:
    """The model-file arrays a network consists of (its first member and the standardisation)."""
    return member_names(0) + [PREFIX + n for n in NORMS]


def members_of(arrays: dict) -> int:
    """How many ensemble members a model file's arrays hold (0: no network)."""
    m = 0
    while f"{member_prefix(m)}head_w2" in arrays:
        m += 1
    return m


def has_network(arrays: dict) -> bool:
    """Whether a model file's arrays hold a learned estimator."""
    return members_of(arrays) > 0


def estimators_of(arrays: dict) -> list[str]:
    """The estimators a model file's arrays can run: ``hmm``, and ``learned`` if they hold one."""
    return ["hmm", "learned"] if has_network(arrays) else ["hmm"]


def check_network(arrays: dict, inputs: int, joints: int, phases: int) -> None:
    """Raise :class:`ModelError` unless the network's arrays are complete and fit together."""
    missing = [n for n in array_names() if n not in arrays]
    if missing:
        raise ModelError(f"the learned estimator is incomplete: missing {', '.join(missing)}")
    a = {n[len(PREFIX):]: arrays[n] for n in array_names()}
    hidden = a["gru0_w_h"].shape[1]
    want = {
        "gru0_w_i": (3 * hidden, inputs), "gru0_w_h": (3 * hidden, hidden), "gru0_b_i": (3 * hidden,), "gru0_b_h": (3 * hidden,),
        "gru1_w_i": (3 * hidden, hidden), "gru1_w_h": (3 * hidden, hidden), "gru1_b_i": (3 * hidden,), "gru1_b_h": (3 * hidden,),
        "y_mean": (inputs,), "y_std": (inputs,), "out_mean": (5,), "out_std": (5,),
    }
    width = a["head_w1"].shape[0]
    size = OutputLayout(joints, phases).size
    want.update({"head_w1": (width, hidden), "head_b1": (width,), "head_w2": (size, width), "head_b2": (size,)})

    def check(name: str, value: np.ndarray, shape: tuple) -> None:
        if value.shape != shape:
            raise ModelError(f"the learned estimator's {name} is {value.shape}, expected {shape}")
        if not np.all(np.isfinite(value)):
            raise ModelError(f"the learned estimator's {name} holds non-finite values")

    for name, shape in want.items():
        check(name, a[name], shape)
    for m in range(1, members_of(arrays)):  # the others' weights: shaped as the first's
        for first, name in zip(member_names(0), member_names(m)):
            if name not in arrays:
                raise ModelError(f"the learned estimator's member {m} is incomplete: missing {name}")
            check(name, arrays[name], want[first[len(PREFIX):]])
    if np.any(a["y_std"] <= 0) or np.any(a["out_std"] <= 0):
        raise ModelError("the learned estimator's spreads must be positive")
    present = [n for n in NOVELTY if PREFIX + n in arrays]
    if present:
        if len(present) < len(NOVELTY):
            raise ModelError(f"the learned estimator's novelty statistics are incomplete: missing {', '.join(PREFIX + n for n in NOVELTY if n not in present)}")
        nov = {n: np.asarray(arrays[PREFIX + n]) for n in NOVELTY}
        levels = nov["novelty_levels"]
        if nov["novelty_mean"].shape != (hidden,) or nov["novelty_whiten"].shape != (hidden, hidden) or levels.ndim != 1 or len(levels) < 2:
            raise ModelError(f"the learned estimator's novelty statistics do not fit its {hidden} units")
        for name, v in nov.items():
            if not np.all(np.isfinite(v)):
                raise ModelError(f"the learned estimator's {name} holds non-finite values")
        if np.any(np.diff(levels) < 0) or levels[0] < 0:
            raise ModelError("the learned estimator's novelty levels must be non-negative and increasing")


@njit(cache=True)
def standardise(y: np.ndarray, mean: np.ndarray, std: np.ndarray, out: np.ndarray) -> None:
    """``out = (y - mean) / std``, 0 (the mean) where ``y`` is not finite."""
    for i in range(y.shape[0]):
        v = (y[i] - mean[i]) / std[i]
        out[i] = v if np.isfinite(v) else 0.0


@njit(cache=True, fastmath=True)
def gru_step(y: np.ndarray, h: np.ndarray, w_i: np.ndarray, w_h: np.ndarray, b_i: np.ndarray, b_h: np.ndarray, gi: np.ndarray, gh: np.ndarray) -> None:
    """One GRU step in place: ``h`` (H,) becomes the state after input ``y`` (D,).

    ``w_i`` (3H, D), ``w_h`` (3H, H), ``b_i`` and ``b_h`` (3H,), float32;
    ``gi``, ``gh`` (3H,) float64 scratch.
    """
    n_h = h.shape[0]
    for r in range(3 * n_h):
        acc = float(b_i[r])
        for c in range(y.shape[0]):
            acc += w_i[r, c] * y[c]
        gi[r] = acc
        acc = float(b_h[r])
        for c in range(n_h):
            acc += w_h[r, c] * h[c]
        gh[r] = acc
    for j in range(n_h):
        r = 1.0 / (1.0 + np.exp(-(gi[j] + gh[j])))
        z = 1.0 / (1.0 + np.exp(-(gi[n_h + j] + gh[n_h + j])))
        n = np.tanh(gi[2 * n_h + j] + r * gh[2 * n_h + j])
        h[j] = (1.0 - z) * n + z * h[j]


@njit(cache=True, fastmath=True)
def head(h: np.ndarray, w1: np.ndarray, b1: np.ndarray, w2: np.ndarray, b2: np.ndarray, hidden: np.ndarray, out: np.ndarray) -> None:
    """``out = w2 relu(w1 h + b1) + b2``; ``hidden`` (W,) scratch."""
    for r in range(w1.shape[0]):
        acc = float(b1[r])
        for c in range(h.shape[0]):
            acc += w1[r, c] * h[c]
        hidden[r] = acc if acc > 0.0 else 0.0
    for r in range(w2.shape[0]):
        acc = float(b2[r])
        for c in range(hidden.shape[0]):
            acc += w2[r, c] * hidden[c]
        out[r] = acc


@njit(cache=True)
def network_step(
    y: np.ndarray, y_mean: np.ndarray, y_std: np.ndarray, y_scaled: np.ndarray, state: np.ndarray,
    w_i0: np.ndarray, w_h0: np.ndarray, b_i0: np.ndarray, b_h0: np.ndarray, w_i1: np.ndarray, w_h1: np.ndarray, b_i1: np.ndarray, b_h1: np.ndarray,
    w1: np.ndarray, b1: np.ndarray, w2: np.ndarray, b2: np.ndarray, gi: np.ndarray, gh: np.ndarray, hidden: np.ndarray, outs: np.ndarray, out: np.ndarray,
) -> None:
    """:func:`standardise`, then for each of ``M`` ensemble members the two
    :func:`gru_step` layers and the :func:`head`, and the members' mean output, in
    one call (one dispatch a frame: on a core that slept since the last frame each
    call costs several microseconds).

    Arguments as theirs, each weight with a leading member axis (``w_i0`` (M, 3H,
    D), ...): ``y`` (D,) into ``y_scaled``; ``state`` (M, 2, H) each member's two
    layers' states, in place; ``outs`` (M, O) each member's output and ``out`` (O,)
    their mean, written."""
    standardise(y, y_mean, y_std, y_scaled)
    members = state.shape[0]
    for m in range(members):
        gru_step(y_scaled, state[m, 0], w_i0[m], w_h0[m], b_i0[m], b_h0[m], gi, gh)
        gru_step(state[m, 0], state[m, 1], w_i1[m], w_h1[m], b_i1[m], b_h1[m], gi, gh)
        head(state[m, 1], w1[m], b1[m], w2[m], b2[m], hidden, outs[m])
    for i in range(out.shape[0]):
        acc = 0.0
        for m in range(members):
            acc += outs[m, i]
        out[i] = acc / members


@njit(cache=True)
def rot6d_to_quat(six: np.ndarray, joints: int, out: np.ndarray) -> None:
    """Rotations from the 6-D representation (6 J,) to quaternions (J, 4), w-first, w >= 0.

    Per joint the two 3-vectors a, b (the matrix's first two columns before
    Gram-Schmidt): c1 = a / |a|, c2 = (b - (c1.b) c1) / |.|, c3 = c1 x c2.
    """
    for j in range(joints):
        a0, a1, a2 = six[6 * j], six[6 * j + 1], six[6 * j + 2]
        b0, b1, b2 = six[6 * j + 3], six[6 * j + 4], six[6 * j + 5]
        na = np.sqrt(a0 * a0 + a1 * a1 + a2 * a2) + 1e-12
        x0, x1, x2 = a0 / na, a1 / na, a2 / na
        d = x0 * b0 + x1 * b1 + x2 * b2
        y0, y1, y2 = b0 - d * x0, b1 - d * x1, b2 - d * x2
        ny = np.sqrt(y0 * y0 + y1 * y1 + y2 * y2) + 1e-12
        y0, y1, y2 = y0 / ny, y1 / ny, y2 / ny
        z0, z1, z2 = x1 * y2 - x2 * y1, x2 * y0 - x0 * y2, x0 * y1 - x1 * y0
        # columns x, y, z: m[r][c]
        m00, m01, m02 = x0, y0, z0
        m10, m11, m12 = x1, y1, z1
        m20, m21, m22 = x2, y2, z2
        tr = m00 + m11 + m22
        if tr > 0.0:
            s = np.sqrt(tr + 1.0) * 2.0
            w, qx, qy, qz = 0.25 * s, (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s
        elif m00 > m11 and m00 > m22:
            s = np.sqrt(1.0 + m00 - m11 - m22) * 2.0
            w, qx, qy, qz = (m21 - m12) / s, 0.25 * s, (m01 + m10) / s, (m02 + m20) / s
        elif m11 > m22:
            s = np.sqrt(1.0 + m11 - m00 - m22) * 2.0
            w, qx, qy, qz = (m02 - m20) / s, (m01 + m10) / s, 0.25 * s, (m12 + m21) / s
        else:
            s = np.sqrt(1.0 + m22 - m00 - m11) * 2.0
            w, qx, qy, qz = (m10 - m01) / s, (m02 + m20) / s, (m12 + m21) / s, 0.25 * s
        sign = 1.0 if w >= 0.0 else -1.0
        n = np.sqrt(w * w + qx * qx + qy * qy + qz * qz)
        out[j, 0], out[j, 1], out[j, 2], out[j, 3] = sign * w / n, sign * qx / n, sign * qy / n, sign * qz / n


class Network:
    """The learned estimator's weights and per-stream state.

    Parameters
    ----------
    arrays : dict of str to ndarray
        A model file's arrays (the ``net_*`` ones are used).
    inputs, joints, phases : int
        The model's IMU features, canonical joints and phases (checked against the weights).
    novelty : bool
        Scale the confidence by the familiarity (if the arrays carry its statistics).
    members : int
        Ensemble members run: the first so many (0: all the arrays hold).
    """

    def __init__(self, arrays: dict, inputs: int, joints: int, phases: int, *, novelty: bool = True, members: int = 0) -> None:
        check_network(arrays, inputs, joints, phases)
        held = members_of(arrays)
        self.members = held if members == 0 else members
        """Ensemble members run."""
        if not 1 <= self.members <= held:
            raise ModelError(f"{members} ensemble members asked for; the model file holds {held}")
        stack = lambda name: np.ascontiguousarray(np.stack([arrays[member_prefix(m) + name] for m in range(self.members)]), dtype=np.float32)  # noqa: E731
        self.layers = [tuple(stack(f"{layer}_{w}") for w in WEIGHTS) for layer in LAYERS]
        self.head = tuple(stack(n) for n in HEAD)
        self.y_mean = np.asarray(arrays[f"{PREFIX}y_mean"], dtype=np.float64)
        self.y_std = np.asarray(arrays[f"{PREFIX}y_std"], dtype=np.float64)
        self.out_mean = np.asarray(arrays[f"{PREFIX}out_mean"], dtype=np.float64)
        self.out_std = np.asarray(arrays[f"{PREFIX}out_std"], dtype=np.float64)
        self.layout = OutputLayout(joints, phases)
        hidden = self.layers[0][1].shape[2]
        self.hidden = hidden
        # Buffers (allocated once).
        self.state = np.zeros((self.members, len(LAYERS), hidden))
        """Each member's layers' states, (M, 2, H)."""
        self.top_state = self.state[0, -1]
        """The first member's top-layer state (H,), a view: what the familiarity measures."""
        self._y = np.zeros(inputs)
        self._gi = np.zeros(3 * hidden)
        self._gh = np.zeros(3 * hidden)
        self._head = np.zeros(self.head[0].shape[1])
        self._quats = np.zeros((joints, 4))
        self._outs = np.zeros((self.members, self.layout.size))
        self.out = np.zeros(self.layout.size)
        """The last step's raw output (:class:`OutputLayout`; the members' mean), root columns standardised."""
        self.novelty = novelty and PREFIX + NOVELTY[0] in arrays
        """Whether :meth:`pose`'s confidence includes the familiarity."""
        if self.novelty:
            self._nov_mean, self._nov_whiten, self._nov_levels = (np.asarray(arrays[PREFIX + n], dtype=np.float64) for n in NOVELTY)
            self._nov_scratch = np.zeros(hidden)

    def reset(self) -> None:
        """Forget the past (a zero state)."""
        self.state[:] = 0.0

    def step(self, y: np.ndarray) -> np.ndarray:
        """Advance by one 30 Hz frame of IMU features ``y`` (D,); non-finite
        values (a dropout) enter as the training mean. Returns :attr:`out`."""
        network_step(y, self.y_mean, self.y_std, self._y, self.state, *self.layers[0], *self.layers[1], *self.head, self._gi, self._gh, self._head, self._outs, self.out)
        return self.out

    def pose(self, reference: np.ndarray, x: np.ndarray, root: int, contacts: int, sensor_yaw: int, phase_posterior: np.ndarray) -> float:
        """The last step's output as pose features ``x`` (X,) with the root motion
        at column ``root``, contacts and the sensor's yaw at theirs, and the phase
        posterior (P,); returns the confidence (:func:`pose_features`)."""
        lay = self.layout
        confidence = pose_features(self.out, lay.joints, lay.root, lay.contacts, lay.sensor_yaw, lay.confidence, lay.phase,
                                   self.out_mean, self.out_std, reference, self._quats, x, root, contacts, sensor_yaw, phase_posterior)
        if self.novelty:
            confidence *= familiarity(self.top_state, self._nov_mean, self._nov_whiten, self._nov_levels, FAMILIAR_SHARE, self._nov_scratch)
        return confidence


@njit(cache=True, fastmath=True)
def novelty_distance(h: np.ndarray, mean: np.ndarray, whiten: np.ndarray, scratch: np.ndarray) -> float:
    """``|whiten (h - mean)|^2``: the squared Mahalanobis distance of a state ``h``
    (H,) from the known states; ``scratch`` (H,)."""
    for i in range(h.shape[0]):
        scratch[i] = h[i] - mean[i]
    d2 = 0.0
    for r in range(whiten.shape[0]):
        acc = 0.0
        for c in range(h.shape[0]):
            acc += whiten[r, c] * scratch[c]
        d2 += acc * acc
    return d2


@njit(cache=True)
def familiarity(h: np.ndarray, mean: np.ndarray, whiten: np.ndarray, levels: np.ndarray, share: float, scratch: np.ndarray) -> float:
    """How familiar a state ``h`` (H,) is, in [0, 1]: 1 unless its distance
    (:func:`novelty_distance`) lies in the outer ``share`` of the calibration
    frames' (``levels`` (L,): their quantiles at ``k / (L - 1)``), falling linearly
    with the share further out to 0 beyond the furthest."""
    d2 = novelty_distance(h, mean, whiten, scratch)
    n = levels.shape[0]
    if d2 <= levels[0]:
        return 1.0
    if d2 >= levels[n - 1]:
        return 0.0
    lo, hi = 0, n - 1
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if levels[mid] <= d2:
            lo = mid
        else:
            hi = mid
    span = levels[hi] - levels[lo]
    frac = (d2 - levels[lo]) / span if span > 0.0 else 0.0
    further = 1.0 - (lo + frac) / (n - 1)
    return min(1.0, further / share)


@njit(cache=True)
def pose_features(out: np.ndarray, joints: int, root_at: int, contacts_at: int, yaw_at: int, confidence_at: int, phase_at: int,
                  out_mean: np.ndarray, out_std: np.ndarray, reference: np.ndarray, quats: np.ndarray,
                  x: np.ndarray, x_root: int, x_contacts: int, x_yaw: int, phase_posterior: np.ndarray) -> float:
    """The network's output (:class:`OutputLayout`) as one frame of the model's pose
    features ``x`` (X,) (rotations on the hemispheres of ``reference`` (J, 4), root
    motion, contact probabilities, the sensor's relative yaw) and its phase
    posterior (P,); returns the confidence in [0, 1]. ``quats`` (J, 4) scratch."""
    rot6d_to_quat(out, joints, quats)
    for j in range(joints):
        d = 0.0
        for c in range(4):
            d += quats[j, c] * reference[j, c]
        sign = 1.0 if d >= 0.0 else -1.0
        for c in range(4):
            x[4 * j + c] = sign * quats[j, c]
    for i in range(5):
        x[x_root + i] = out_mean[i] + out_std[i] * out[root_at + i]
    for i in range(2):
        x[x_contacts + i] = 1.0 / (1.0 + np.exp(-out[contacts_at + i]))
    c, s = out[yaw_at], out[yaw_at + 1]
    n = np.sqrt(c * c + s * s) + 1e-12
    x[x_yaw], x[x_yaw + 1] = c / n, s / n
    top = out[phase_at]
    for i in range(phase_posterior.shape[0]):
        top = max(top, out[phase_at + i])
    total = 0.0
    for i in range(phase_posterior.shape[0]):
        phase_posterior[i] = np.exp(out[phase_at + i] - top)
        total += phase_posterior[i]
    for i in range(phase_posterior.shape[0]):
        phase_posterior[i] /= total
    return 1.0 / (1.0 + np.exp(-out[confidence_at]))
