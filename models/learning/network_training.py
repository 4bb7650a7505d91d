"""Training the learned estimator (:mod:`gaitcast.models.runtime.network`) with JAX and optax.

Only training needs them (the ``train`` extra: ``pip install 'gaitcast[train]'``);
the run time reads the weights from the model file with numpy and numba.

The network sees 3 s windows of a take's 30 Hz IMU features (a shorter take: the
whole take), its state starting at zero, each take's frames as likely to be drawn
as any other take's (:attr:`NetworkConfig.draw`), and is trained on:

- **positions**: forward kinematics of its rotations on the take's own canonical
  skeleton (the person's proportions), hips-relative and heading-free, against
  the take's: mean joint distance (metres), and the same on frame-to-frame
  changes (a velocity term: a jittering pose costs even when each frame is near);
- **rotations**: squared distance of the rotation matrices;
- the standardised **root motion** (delta, yaw delta, height) and the sensor's
  yaw relative to the heading (squared error), the **foot contacts** (binary
  cross-entropy) and the **gait phase** of the take's segmentation (cross-entropy);
- a **confidence**: the probability of the frame's own position error being small,
  ``exp(-error / 5 cm)``, as a target it cannot move (binary cross-entropy).

Each window's sensor is augmented as a real one differs from the virtual one:
its frame turned about a random axis (mounting), a gyro bias and an accelerometer
scale error drawn per window.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass

import numpy as np

from gaitcast.errors import ConfigError, DataError, ModelError
from gaitcast.models import quat
from gaitcast.models.learning.segmentation import PHASES
from gaitcast.models.motion import canonical
from gaitcast.models.progress import progress
from gaitcast.models.runtime.network import HEAD, LAYERS, NORMS, PREFIX, WEIGHTS, Network, OutputLayout, member_names
from gaitcast.models.runtime.reconstructor import PoseColumns


@dataclass(frozen=True)
class NetworkConfig:
    """How the learned estimator is trained (recorded in the model).

    Attributes
    ----------
    hidden : int
        GRU units per layer.
    head : int
        Units of the head's hidden layer.
    window : int
        Frames (30 Hz) per training sequence.
    batch : int
        Sequences per step.
    steps : int
        Optimiser steps.
    learning_rate : float
        Peak of the cosine schedule (Adam).
    misalign_deg, gyro_bias, accel_scale : float
        Augmentation: the largest mount rotation, the gyro bias's standard
        deviation (rad/s), the accelerometer scale error's (fraction).
    axial_sign : bool
        Augmentation: the rate about the shin's own axis (``gyro_y``) with a sign
        drawn per window. Motion-capture solvers disagree on the shank's axial
        rotation (Bandai's runs opposite to CMU's); off by default (not measured
        on a protocol yet).
    members : int
        Networks trained (an ensemble whose outputs the run time averages), each
        from its own random start and draw of windows (``seed``, ``seed + 1``, ...).
    draw : {"frames", "starts"}
        How likely each window start is. ``"frames"``: every take's frames are as
        likely to be trained on as any other take's, whatever its length (a take
        shorter than ``window`` has one start, which is drawn as often as ``window``
        starts of a long take). ``"starts"`` (before 2026-12-25): every start as
        likely, which left the frames of a take shorter than the window 1/90 of a
        long take's weight: on CMU, the 154 takes under 3 s (21 % of the takes,
        almost all its running) held 2.9 % of the frames and 0.04 % of the frames drawn.
    balance : float
        Reweights the draw by behaviour: each window start's weight is multiplied
        by ``n ** -balance``, ``n`` the summed weight of the starts whose middle
        frame is segmented as the same behaviour as its own (walk, run, turn-left,
        ..., the frames in no segment as one more class). 0: as ``draw`` says;
        1: every behaviour as often.
    """

    hidden: int = 128
    head: int = 256
    window: int = 90
    batch: int = 32
    steps: int = 2000
    learning_rate: float = 2e-3
    seed: int = 0
    misalign_deg: float = 8.0
    gyro_bias: float = 0.02
    accel_scale: float = 0.02
    axial_sign: bool = False
    draw: str = "frames"
    balance: float = 0.0
    members: int = 3
    w_position: float = 1.0
    w_velocity: float = 2.0
    w_rotation: float = 0.02
    w_root: float = 0.01
    w_contact: float = 0.005
    w_phase: float = 0.005
    w_confidence: float = 0.002


def require_jax():
    """Import JAX and optax, or raise a :class:`ConfigError` naming the extra."""
    import logging

    logging.getLogger("jax._src.xla_bridge").setLevel(logging.WARNING)  # not "Unable to initialize backend 'tpu'" at INFO
    try:
        import jax
        import optax
    except ImportError as exc:
        raise ConfigError(f"training the learned estimator needs JAX and optax ({exc.name} is missing): pip install 'gaitcast[train]'") from None
    return jax, optax


def network_config(steps: int, members: int = NetworkConfig.members) -> NetworkConfig:
    """The training settings a command asks for with ``--network-steps`` and
    ``--network-members``, once JAX is known to be there (before hours of work,
    not after them)."""
    require_jax()
    if steps < 1:
        raise ConfigError(f"--network-steps {steps}: at least 1")
    if members < 1:
        raise ConfigError(f"--network-members {members}: at least 1")
    return NetworkConfig(steps=steps, members=members)


@dataclass
class Sequences:
    """Every training take's frames, end to end, with where each take starts."""

    y: np.ndarray  # (N, D) float32 IMU features
    rot: np.ndarray  # (N, J, 3, 3) float32 local rotation matrices (hips heading-free)
    pos: np.ndarray  # (N, J, 3) float32 hips-relative, heading-free positions
    root: np.ndarray  # (N, 5) root delta, yaw delta, root height
    sensor_yaw: np.ndarray  # (N, 2)
    contacts: np.ndarray  # (N, 2) in [0, 1]
    phase: np.ndarray  # (N,) int32, -1 where no phase
    take: np.ndarray  # (N,) int64: each frame's take (row of ``offsets``)
    offsets: np.ndarray  # (n, J, 3) float32: each take's canonical skeleton
    end: np.ndarray  # (N,) int64: where each frame's take ends (a window stops counting there)
    starts: np.ndarray  # (n,) window start frames allowed


def sequences(takes: list, model, window: int = 90) -> Sequences:
    """The training material of prepared takes (:class:`gaitcast.models.learning.training.Take`)
    in the model's pose layout and phases; windows of ``window`` frames start
    anywhere they fit in their take (a shorter take: at its start only; how often
    each start is drawn: :func:`window_weights`)."""
    cols = PoseColumns.of(model)
    if min(cols.contacts, cols.sensor_yaw) < 0:
        raise ModelError("the model's pose features lack the foot contacts or the sensor's yaw (a model from before them): retrain it")
    n_rot = cols.root_delta
    joints = n_rot // 4
    phase_id = {(b, p): i for i, (b, p) in enumerate(model.meta["phases"])}
    parts: dict[str, list] = {k: [] for k in ("y", "rot", "pos", "root", "sensor_yaw", "contacts", "phase")}
    starts, ends, take_of, offsets, at = [], [], [], [], 0
    for t in takes:
        n = len(t.y)
        if n < 8:
            continue
        q = quat.normalize(t.x[:n, :n_rot].reshape(n, joints, 4))
        rot = quat.to_matrix(q)
        translations = np.broadcast_to(t.offsets, (n, joints, 3)).copy()
        translations[:, 0] = 0.0  # hips-relative
        phase = np.full(n, -1, dtype=np.int32)
        for s in t.segments:
            key = (s.behaviour, PHASES[s.behaviour][s.phase])
            if key in phase_id:
                phase[s.start : min(s.stop, n)] = phase_id[key]
        parts["y"].append(t.y[:n].astype(np.float32))
        parts["rot"].append(rot.astype(np.float32))
        parts["pos"].append(canonical.skeleton(t.offsets).forward_kinematics(q, translations)[1].astype(np.float32))
        parts["root"].append(t.x[:n, cols.root_delta : cols.root_delta + 5])
        parts["sensor_yaw"].append(t.x[:n, cols.sensor_yaw : cols.sensor_yaw + 2])
        parts["contacts"].append(np.clip(t.x[:n, cols.contacts : cols.contacts + 2], 0.0, 1.0))
        parts["phase"].append(phase)
        take_of.append(np.full(n, len(offsets)))
        offsets.append(np.asarray(t.offsets, dtype=np.float32))
        starts.append(np.arange(at, at + max(n - window + 1, 1)))
        ends.append(np.full(n, at + n))
        at += n
    if not starts:
        raise DataError("no take of 8 frames or more to train the learned estimator on")
    cat = {k: np.concatenate(v).astype(np.int32 if k == "phase" else np.float32) for k, v in parts.items()}
    return Sequences(**cat, take=np.concatenate(take_of), offsets=np.stack(offsets), end=np.concatenate(ends), starts=np.concatenate(starts))


def init_params(rng: np.random.Generator, inputs: int, outputs: int, config: NetworkConfig) -> dict:
    """Glorot-uniform weights, zero biases (the GRU's update gate biased to keep its state)."""
    h, w = config.hidden, config.head

    def glorot(rows, cols):
        lim = np.sqrt(6.0 / (rows + cols))
        return rng.uniform(-lim, lim, (rows, cols)).astype(np.float32)

    params = {}
    for layer, d in zip(LAYERS, (inputs, h)):
        b = np.zeros(3 * h, np.float32)
        b[h : 2 * h] = 1.0
        params[layer] = {"w_i": glorot(3 * h, d), "w_h": glorot(3 * h, h), "b_i": b, "b_h": np.zeros(3 * h, np.float32)}
    params["head"] = {"w1": glorot(w, h), "b1": np.zeros(w, np.float32), "w2": glorot(outputs, w) * 0.1, "b2": np.zeros(outputs, np.float32)}
    return params


def build_functions(jax, layout: OutputLayout):
    """The network's forward pass over (T, B, D) and the 6-D -> matrix map, in JAX."""
    jnp = jax.numpy

    def gru(p, ys, h0):
        hidden = p["w_h"].shape[1]
        gi_all = ys @ p["w_i"].T + p["b_i"]

        def cell(h, gi):
            gh = h @ p["w_h"].T + p["b_h"]
            r = jax.nn.sigmoid(gi[..., :hidden] + gh[..., :hidden])
            z = jax.nn.sigmoid(gi[..., hidden : 2 * hidden] + gh[..., hidden : 2 * hidden])
            n = jnp.tanh(gi[..., 2 * hidden :] + r * gh[..., 2 * hidden :])
            h = (1.0 - z) * n + z * h
            return h, h

        return jax.lax.scan(cell, h0, gi_all)

    def forward(params, ys):
        """(T, B, D) standardised features -> (T, B, O) outputs."""
        h = ys
        for layer in LAYERS:
            h0 = jnp.zeros(ys.shape[1:-1] + (params[layer]["w_h"].shape[1],), ys.dtype)
            _, h = gru(params[layer], h, h0)
        hd = params["head"]
        return jax.nn.relu(h @ hd["w1"].T + hd["b1"]) @ hd["w2"].T + hd["b2"]

    def to_matrix(six):
        """(..., J, 6) -> (..., J, 3, 3), columns from Gram-Schmidt."""
        a, b = six[..., :3], six[..., 3:]
        x = a / (jnp.linalg.norm(a, axis=-1, keepdims=True) + 1e-8)
        b = b - jnp.sum(x * b, axis=-1, keepdims=True) * x
        y = b / (jnp.linalg.norm(b, axis=-1, keepdims=True) + 1e-8)
        z = jnp.cross(x, y)
        return jnp.stack((x, y, z), axis=-1)

    def fk(rot, offsets):
        parents = canonical.PARENTS
        g = [rot[..., 0, :, :]]
        pos = [jnp.zeros(rot.shape[:-3] + (3,), rot.dtype)]
        for j in range(1, len(parents)):
            p = int(parents[j])
            g.append(g[p] @ rot[..., j, :, :])
            pos.append(pos[p] + jnp.einsum("...ab,...b->...a", g[p], offsets[..., j, :]))
        return jnp.stack(pos, axis=-2)

    return forward, to_matrix, fk


def train_network(takes: list, model, config: NetworkConfig = NetworkConfig(), show_progress: bool = True, calibration: list | None = None) -> tuple[dict, dict]:
    """Train the learned estimator on prepared takes for ``model``'s layout.

    ``calibration``: takes held out of training (the model's validation takes) on
    which the novelty statistics' distances are calibrated (:func:`novelty_arrays`;
    none: the training takes).

    Returns
    -------
    arrays : dict of str to ndarray
        The ``net_*`` arrays for the model file.
    summary : dict
        Settings, training frames, seconds and the loss at the start and the end.
    """
    jax, optax = require_jax()
    jnp = jax.numpy
    started = time.perf_counter()
    data = sequences(takes, model, config.window)
    joints = data.rot.shape[1]
    layout = OutputLayout(joints, len(model.meta["phases"]))
    y_mean, y_std = data.y.mean(axis=0), data.y.std(axis=0) + 1e-6
    out_mean, out_std = data.root.mean(axis=0), data.root.std(axis=0) + 1e-6
    forward, to_matrix, fk = build_functions(jax, layout)
    t_len, n_phase = config.window, layout.phases

    def loss_fn(params, batch):
        ys, rot_t, pos_t, root_t, yaw_t, con_t, ph_t, off, live = batch  # live (T, B): the frame is in the window's take
        out = forward(params, ys)  # (T, B, O)
        rot = to_matrix(out[..., : 6 * joints].reshape(out.shape[:-1] + (joints, 6)))
        pos = fk(rot, off)
        n_live = jnp.maximum(live.sum(), 1.0)
        mean = lambda v: jnp.sum(v * live) / n_live  # noqa: E731  (T, B) -> the mean over live frames
        err = jnp.linalg.norm(pos - pos_t, axis=-1)  # (T, B, J)
        l_pos = mean(err.mean(axis=-1))
        dv = (pos[1:] - pos[:-1]) - (pos_t[1:] - pos_t[:-1])
        l_vel = jnp.sum(jnp.linalg.norm(dv, axis=-1).mean(axis=-1) * live[1:]) / n_live
        l_rot = mean(jnp.sum((rot - rot_t) ** 2, axis=(-1, -2)).mean(axis=-1))
        l_root = mean(jnp.mean((out[..., layout.root : layout.root + 5] - root_t) ** 2, axis=-1))
        l_root += mean(jnp.mean((out[..., layout.sensor_yaw : layout.sensor_yaw + 2] - yaw_t) ** 2, axis=-1))
        l_con = mean(optax.sigmoid_binary_cross_entropy(out[..., layout.contacts : layout.contacts + 2], con_t).mean(axis=-1))
        labelled = (ph_t >= 0) * live
        ce = optax.softmax_cross_entropy_with_integer_labels(out[..., layout.phase : layout.phase + n_phase], jnp.maximum(ph_t, 0))
        l_ph = jnp.sum(ce * labelled) / jnp.maximum(labelled.sum(), 1)
        target = jnp.exp(-jax.lax.stop_gradient(err.mean(axis=-1)) / 0.05)
        l_conf = mean(optax.sigmoid_binary_cross_entropy(out[..., layout.confidence], target))
        c = config
        total = (c.w_position * l_pos + c.w_velocity * l_vel + c.w_rotation * l_rot + c.w_root * l_root
                 + c.w_contact * l_con + c.w_phase * l_ph + c.w_confidence * l_conf)
        return total, {"position_m": l_pos, "velocity_m": l_vel}

    schedule = optax.warmup_cosine_decay_schedule(0.0, config.learning_rate, min(200, config.steps // 10 + 1), config.steps, config.learning_rate * 0.02)
    opt = optax.chain(optax.clip_by_global_norm(1.0), optax.adam(schedule))

    @jax.jit
    def train_step(params, opt_state, batch):
        (loss, parts), grads = jax.value_and_grad(loss_fn, has_aux=True)(params, batch)
        updates, opt_state = opt.update(grads, opt_state, params)
        return optax.apply_updates(params, updates), opt_state, loss, parts

    draw = window_weights(data, model.meta["phases"], config.window, config.balance, config.draw)

    def make_batch(rng):
        starts = rng.choice(data.starts, config.batch, p=draw)
        idx = np.minimum(starts[None, :] + np.arange(t_len)[:, None], len(data.y) - 1)  # (T, B)
        y = (augment(data.y[idx], rng, config) - y_mean) / y_std
        root = (data.root[idx] - out_mean) / out_std
        # numpy arrays straight into the jitted step: one transfer, no dispatch per array
        live = (starts[None, :] + np.arange(t_len)[:, None] < data.end[starts][None, :]).astype(np.float32)
        return (y.astype(np.float32), data.rot[idx], data.pos[idx], root.astype(np.float32), data.sensor_yaw[idx], data.contacts[idx],
                data.phase[idx], data.offsets[data.take[starts]], live)

    # Each member from its own random start and its own draw of windows (seed,
    # seed + 1, ...): the first is the network a single-member training makes.
    histories, members = [], []
    desc = "training the network" if config.members == 1 else f"training {config.members} networks"
    for i in progress(range(config.members * config.steps), desc=desc, unit="step", enabled=show_progress):
        m, step = divmod(i, config.steps)
        if step == 0:
            rng = np.random.default_rng(config.seed + m)
            params = jax.tree_util.tree_map(jnp.asarray, init_params(rng, data.y.shape[1], layout.size, config))
            opt_state = opt.init(params)
            histories.append([])
        params, opt_state, loss, parts = train_step(params, opt_state, make_batch(rng))
        if step % 100 == 0 or step == config.steps - 1:
            histories[-1].append({"step": step, "loss": float(loss), **{k: float(v) for k, v in parts.items()}})
        if step == config.steps - 1:
            members.append(jax.tree_util.tree_map(np.asarray, params))
    # The weights are stored in float16 (the run time computes in float32 and
    # float64): three members then fit the bundled file's 16 MB. Rounding the
    # default's single network so left its poses on its 72 validation takes as
    # they were (5.936 cm, jerk 113.7, both ways).
    f16 = lambda v: np.ascontiguousarray(v, dtype=np.float16)  # noqa: E731
    arrays = {}
    for m, p in enumerate(members):
        weights = [p[layer][w] for layer in LAYERS for w in WEIGHTS] + [p["head"][name.split("_")[1]] for name in HEAD]
        arrays.update(zip(member_names(m), map(f16, weights)))
    arrays.update({PREFIX + name: np.ascontiguousarray(v, dtype=np.float32) for name, v in zip(NORMS, (y_mean, y_std, out_mean, out_std))})
    inputs, phases = data.y.shape[1], len(model.meta["phases"])
    arrays.update(novelty_arrays(Network(arrays, inputs, joints, phases, members=1), takes, calibration or takes))  # the first member's states: what the familiarity reads
    summary = {"config": asdict(config), "frames": int(len(data.y)), "seconds": round(time.perf_counter() - started, 1),
               "first": histories[0][0], "last": histories[0][-1], "last_per_member": [h[-1] for h in histories], "novelty_calibration_takes": len(calibration or takes),
               "novelty_calibrated_on": "validation takes" if calibration else "training takes (no validation takes)"}
    return arrays, summary


def window_weights(data: Sequences, phases: list, window: int, balance: float, draw: str = "frames") -> np.ndarray | None:
    """The probability of drawing each of ``data.starts`` (see
    :attr:`NetworkConfig.draw` and :attr:`NetworkConfig.balance`), or None for
    every start alike (``draw`` "starts", ``balance`` 0).

    Parameters
    ----------
    data : Sequences
    phases : list of (behaviour, phase)
        The model's phases (``data.phase`` indexes them).
    window : int
        Frames per window.
    balance : float
        The behaviour exponent.
    draw : {"frames", "starts"}

    Returns
    -------
    (n,) float64 or None
        Sums to one.

    Raises
    ------
    ConfigError
        An unknown ``draw``.
    """
    if draw not in ("frames", "starts"):
        raise ConfigError(f"network draw {draw!r}: one of 'frames', 'starts'")
    if draw == "starts" and balance == 0.0:
        return None
    weight = np.ones(len(data.starts))
    if draw == "frames":
        # A take of n frames has s starts whose windows hold min(n, window) live
        # frames each: drawing it n / min(n, window) times as often as one
        # window gives each take's frames the same weight.
        take = data.take[data.starts]
        frames = np.bincount(data.take).astype(np.float64)
        starts = np.bincount(take, minlength=len(frames)).astype(np.float64)
        weight = (frames / (np.minimum(frames, window) * np.maximum(starts, 1.0)))[take]
    if balance != 0.0:
        names = sorted({b for b, _ in phases})
        of_phase = np.array([names.index(b) for b, _ in phases] + [len(names)])  # the last: in no segment (phase -1)
        middle = np.minimum(data.starts + window // 2, data.end[data.starts] - 1)
        label = of_phase[data.phase[middle]]
        mass = np.bincount(label, weights=weight, minlength=len(names) + 1)
        weight = weight * mass[label] ** -balance
    return weight / weight.sum()


def hidden_states(net: Network, y: np.ndarray) -> np.ndarray:
    """The network's top-layer state (its first member's) after each frame of a
    take ``y`` (F, D), from a zero state: (F, H). Leaves ``net`` in the take's last state."""
    net.reset()
    out = np.empty((len(y), net.hidden))
    for t in range(len(y)):
        net.step(y[t])
        out[t] = net.top_state
    return out


def novelty_arrays(net: Network, takes: list, calibration: list, levels: int = 1001, ridge: float = 1e-3) -> dict:
    """The familiarity's statistics (:data:`gaitcast.models.runtime.network.NOVELTY`):
    the mean and a whitening matrix of the network's top-layer state over the
    training takes' frames (covariance plus ``ridge`` times its mean variance on the
    diagonal: saturated units have almost none), and the quantiles of the squared
    distances on the ``calibration`` takes' frames (held out of training, so the
    scale is that of known motion the network did not fit)."""
    states = np.concatenate([hidden_states(net, t.y) for t in takes])
    mean = states.mean(axis=0)
    cov = np.cov(states, rowvar=False)
    cov[np.diag_indices_from(cov)] += ridge * np.trace(cov) / len(cov) + 1e-12  # a state that never moves: no division by zero
    e, v = np.linalg.eigh(cov)
    whiten = (v / np.sqrt(e)).T  # |whiten (h - mean)|^2 = (h - mean)^T cov^-1 (h - mean)
    z = (np.concatenate([hidden_states(net, t.y) for t in calibration]) - mean) @ whiten.T
    levels_d2 = np.quantile(np.sum(z * z, axis=1), np.linspace(0.0, 1.0, levels))
    return {f"{PREFIX}novelty_mean": mean.astype(np.float32), f"{PREFIX}novelty_whiten": whiten.astype(np.float32),
            f"{PREFIX}novelty_levels": levels_d2.astype(np.float32)}


def augment(y: np.ndarray, rng: np.random.Generator, config: NetworkConfig) -> np.ndarray:
    """Each sequence's sensor (axis 1 of ``y``, (T, B, D)) turned about a random axis
    by up to ``misalign_deg``, with a gyro bias and an accelerometer scale error.

    The features are 3-vectors in the sensor frame (specific force, angular rate,
    and the up direction if present): a turned mount turns each of them alike."""
    b = y.shape[1]
    axis = rng.normal(size=(b, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    angle = np.radians(config.misalign_deg) * np.sqrt(rng.uniform(size=b))
    m = quat.to_matrix(quat.from_axis_angle(axis, angle)).astype(np.float32)  # (B, 3, 3)
    out = np.empty_like(y)
    for k in range(y.shape[2] // 3):
        out[..., 3 * k : 3 * k + 3] = np.einsum("bij,tbj->tbi", m, y[..., 3 * k : 3 * k + 3])
    out[..., 0:3] *= (1.0 + config.accel_scale * rng.normal(size=(b, 1))).astype(np.float32)
    out[..., 3:6] += (config.gyro_bias * rng.normal(size=(b, 3))).astype(np.float32)
    if config.axial_sign:
        out[..., 4] *= rng.choice(np.array([-1.0, 1.0], dtype=np.float32), size=b)
    return out
