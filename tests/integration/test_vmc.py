"""VMC out, received by a program that shares no code with gaitcast: a Node.js
script on the npm ``osc`` package (``vmc_receiver/``), on real UDP sockets on
127.0.0.1. Both senders: ``gaitcast vmc`` subscribed to a live daemon, and the
daemon's own ``[vmc] to`` (here ``--vmc``). Needs node and npm on PATH."""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest
import zmq

from gaitcast.clients.subscriber import PoseFrame, Subscriber
from gaitcast.daemon.service import meta_fields
from gaitcast.models.learning.hmm import HierarchicalModel
from gaitcast.models.motion import canonical
from gaitcast.models.motion.samples import resolve_model
from gaitcast.protocol import wire

RECEIVER = Path(__file__).resolve().parent / "vmc_receiver"
NODE = shutil.which("node")
BONES = [canonical.unity_name(j) for j in canonical.JOINTS]


@pytest.fixture(scope="module")
def receiver_folder(npm_modules, tmp_path_factory) -> Path:
    modules = npm_modules(RECEIVER, "import('osc').then(() => 0)")
    work = tmp_path_factory.mktemp("vmc_receiver")
    for name in ("receiver.mjs", "package.json"):
        shutil.copy2(RECEIVER / name, work / name)
    (work / "node_modules").symlink_to(modules, target_is_directory=True)
    return work


class Receiver:
    """``node receiver.mjs --seconds S``: its UDP port, then its bundles (JSON lines)
    for S seconds from the first."""

    def __init__(self, folder: Path, seconds: float) -> None:
        self.out = tempfile.TemporaryFile(mode="w+")
        self.err = tempfile.TemporaryFile(mode="w+")
        self.proc = subprocess.Popen([NODE, "receiver.mjs", "--seconds", str(seconds)], cwd=folder, stdout=self.out, stderr=self.err, text=True)
        self.seconds = seconds
        deadline = time.monotonic() + 20
        while True:
            self.out.seek(0)
            first = self.out.readline()
            if first.endswith("\n"):
                self.port = json.loads(first)["listening"]
                break
            assert self.proc.poll() is None and time.monotonic() < deadline, self._stderr()
            time.sleep(0.05)

    def _stderr(self) -> str:
        self.err.seek(0)
        return self.err.read()

    def bundles(self) -> list[dict]:
        """Wait for the receiver to finish; its bundles."""
        try:
            self.proc.wait(timeout=self.seconds + 60)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            pytest.fail(f"the receiver did not finish: {self._stderr()[-2000:]}")
        assert self.proc.returncode == 0, self._stderr()
        self.out.seek(0)
        return [json.loads(line) for line in self.out.read().splitlines()[1:]]


def _vmc(*args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "gaitcast", "vmc", *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _qrot(q, v):
    """Rotate v by the quaternion q = (x, y, z, w) (Unity's component order)."""
    x, y, z, w = q
    u = np.array([x, y, z])
    return v + 2.0 * np.cross(u, np.cross(u, v) + w * v)


def _qmul(a, b):
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array([aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz])


def unity_world(bundle: dict) -> dict[str, np.ndarray]:
    """World positions of the bones in Unity's frame, by forward kinematics from the
    root transform and the bones' local positions and rotations."""
    root = np.array(bundle["root"], dtype=np.float64)
    rot = {None: root[3:]}
    pos = {None: root[:3]}
    out = {}
    for j, name in enumerate(canonical.JOINTS):
        p = canonical.PARENTS[j]
        parent = canonical.JOINTS[p] if p >= 0 else None
        local = np.array(bundle["bones"][canonical.unity_name(name)], dtype=np.float64)
        pos[name] = pos[parent] + _qrot(rot[parent], local[:3])
        rot[name] = _qmul(rot[parent], local[3:])
        out[canonical.unity_name(name)] = pos[name]
    return out


def _steady_window(bundles: list[dict], seconds: float) -> list[dict]:
    """The bundles of ``seconds`` from the stream's second second on, by the
    sender's clock (``/VMC/Ext/T``)."""
    t0 = bundles[0]["t"] + 1.0
    assert bundles[-1]["t"] >= t0 + seconds, "the stream is shorter than the window"
    return [b for b in bundles if t0 <= b["t"] < t0 + seconds]


def _align(stream: list[float], sent: list[float], min_overlap: int = 200) -> float:
    """The smallest worst difference between the two sequences over any alignment
    overlapping by at least ``min_overlap`` frames."""
    a, b = np.array(stream), np.array(sent)
    best = math.inf
    for shift in range(-len(b) + min_overlap, len(a) - min_overlap + 1):
        lo, hi = max(0, shift), min(len(a), shift + len(b))
        if hi - lo >= min_overlap:
            best = min(best, float(np.abs(a[lo:hi] - b[lo - shift : hi - shift]).max()))
    return best


@pytest.mark.skipif(NODE is None or shutil.which("npm") is None, reason="the VMC receiver needs node and npm on PATH")
def test_vmc_from_a_live_daemon_bridge_and_daemon_option(stack, receiver_folder):
    direct = Receiver(receiver_folder, seconds=12.5)  # the daemon's own [vmc] to
    bridged = Receiver(receiver_folder, seconds=12.5)  # gaitcast vmc
    s = stack(daemon_args=("--vmc", f"127.0.0.1:{direct.port}"))
    bridge = _vmc("--endpoint", s.endpoint, "--to", f"127.0.0.1:{bridged.port}", "--duration", "16")
    heights, grounds = [], []
    with Subscriber(s.endpoint) as sub:
        end = time.monotonic() + 14
        while time.monotonic() < end:
            out = sub.receive(timeout=0.5)
            if isinstance(out, PoseFrame):
                heights.append(out.fields["root_position"][1])
                grounds.append(out.fields["root_position"][0])
    _, err = bridge.communicate(timeout=30)
    assert bridge.returncode == 0, err
    for name, rec in (("daemon [vmc]", direct), ("gaitcast vmc", bridged)):
        bundles = rec.bundles()
        window = _steady_window(bundles, 10.0)
        assert 297 <= len(window) <= 303, (name, len(window))
        for b in bundles:
            assert b["order"] == BONES, name  # every HumanBodyBones the canonical body maps, in order
            assert b["ok"][0] == 1
            q = np.array([v[3:] for v in b["bones"].values()] + [b["root"][3:]])
            assert np.abs(np.linalg.norm(q, axis=1) - 1.0).max() < 1e-5, name
        # The Hips' height (its local position above the root transform on the
        # floor) is the stream's root height; the root's x is mirrored.
        assert _align(heights, [b["bones"]["Hips"][1] for b in bundles]) < 1e-3, name
        assert _align(grounds, [-b["root"][0] for b in bundles]) < 1e-3, name
        assert all(b["root"][1] == 0.0 for b in bundles)


@pytest.mark.skipif(NODE is None or shutil.which("npm") is None, reason="the VMC receiver needs node and npm on PATH")
def test_the_left_foot_lands_on_the_avatars_left(receiver_folder):
    """A known pose from a publisher of the test's own: facing gaitcast's +X (heading
    90 degrees, turned left), left thigh raised forward. After the handedness
    conversion the avatar's left foot is on its left (against the avatar's right
    axis, root rotation applied to Unity's +X), in front of the hips, and the hips
    are where the stream's root is, mirrored."""
    model = HierarchicalModel.load(resolve_model("default"))
    meta = meta_fields(model, "default", "ped09", "known0001", [], 0)
    J = len(meta["joints"])
    rot = np.tile([1.0, 0.0, 0.0, 0.0], (J, 1))
    knee_up = -math.pi / 3  # about the body's +X (its left) negative: the thigh swings forward
    rot[canonical.JOINTS.index("leftUpperLeg")] = [math.cos(knee_up / 2), math.sin(knee_up / 2), 0.0, 0.0]
    pose = {"seq": 0, "session": "known0001", "rot": wire.pack_floats(rot.ravel()), "root_position": [1.0, 0.93, 2.0], "heading": math.pi / 2}

    ctx = zmq.Context.instance()
    pub = ctx.socket(zmq.XPUB)
    pub.setsockopt(zmq.LINGER, 0)
    port = pub.bind_to_random_port("tcp://127.0.0.1")
    rec = Receiver(receiver_folder, seconds=3)
    bridge = _vmc("--endpoint", f"tcp://127.0.0.1:{port}", "--to", f"127.0.0.1:{rec.port}", "--duration", "4")
    try:
        assert pub.poll(20_000), "gaitcast vmc did not subscribe"
        pub.recv()
        pub.send_multipart(wire.encode("ped09", "meta", meta))
        for seq in range(60):
            pub.send_multipart(wire.encode("ped09", "pose", {**pose, "seq": seq}))
            time.sleep(1 / 30)
        _, err = bridge.communicate(timeout=30)
    finally:
        pub.close(0)
    assert bridge.returncode == 0, err
    bundles = rec.bundles()
    assert len(bundles) >= 50, err
    world = unity_world(bundles[-1])
    hips = world["Hips"]
    assert hips == pytest.approx([-1.0, 0.93, 2.0], abs=1e-3)
    root_q = np.array(bundles[-1]["root"][3:])
    right, forward = _qrot(root_q, np.array([1.0, 0, 0])), _qrot(root_q, np.array([0, 0, 1.0]))
    assert forward == pytest.approx([-1.0, 0.0, 0.0], abs=1e-5)  # gaitcast +X is Unity -X
    for side, sign in (("Left", -1.0), ("Right", 1.0)):
        for bone in ("UpperLeg", "Foot", "Hand"):
            assert sign * np.dot(world[side + bone] - hips, right) > 0.03, (side, bone)
    assert np.dot(world["LeftFoot"] - hips, forward) > 0.2  # the raised leg is in front
    assert abs(np.dot(world["RightFoot"] - hips, forward)) < 0.1
