"""``gaitcast record`` as a real subprocess against a real emulator + daemon: the
BVH it writes is read back by the independent PyPI parser and by ours; a SIGTERM
(or SIGKILL, then --recover) mid-recording keeps every frame received."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time

import numpy as np
import pytest
from bvh import Bvh

from gaitcast.clients.subscriber import Subscriber
from gaitcast.models import quat
from gaitcast.models.motion.bvh import read_bvh
from gaitcast.protocol import wire


def _record(*args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "gaitcast", "record", *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _meta(endpoint: str) -> wire.Message:
    with Subscriber(endpoint) as sub:
        end = time.monotonic() + 20
        while time.monotonic() < end:
            msg = sub.receive(1.0)
            if isinstance(msg, wire.Message) and msg.kind == "meta":
                return msg
    raise AssertionError("no meta from the daemon")


def _motion_lines(path: str) -> list[str]:
    lines = open(path).read().splitlines()
    return lines[lines.index("MOTION") + 3:]


def _partial_frames(path: str) -> int:
    """The Frames: count of a recording in progress (0 before it exists)."""
    try:
        with open(path) as f:
            for line in f:
                if line.startswith("Frames:"):
                    return int(line.split()[1])
    except (OSError, ValueError, IndexError):
        pass
    return 0


def _wait_partial(path: str, frames: int, proc: subprocess.Popen, timeout: float = 40.0) -> int:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        assert proc.poll() is None, proc.communicate()
        n = _partial_frames(path)
        if n >= frames:
            return n
        time.sleep(0.05)
    raise AssertionError(f"{path}: fewer than {frames} frames after {timeout} s")


def test_record_a_walk_to_bvh(stack, tmp_path):
    s = stack()
    meta = _meta(s.endpoint)
    out = str(tmp_path / "take.bvh")
    proc = _record("-o", out, "--endpoint", s.endpoint, "--frames", "90", "--json")
    stdout, stderr = proc.communicate(timeout=90)
    assert proc.returncode == 0, stderr
    summary = json.loads(stdout)
    assert "recording gaitcast/ped01/" in stderr and "first subject seen" in stderr
    assert summary["subject"] == "ped01" and summary["path"] == out and summary["stopped"] == "frames"
    assert summary["frames"] == summary["received"] + summary["gaps_filled"] >= 85
    assert not os.path.exists(out + ".partial") and not os.path.exists(out + ".tmp")

    text = open(out).read()
    b = Bvh(text)  # the independent PyPI parser
    assert b.get_joints_names() == list(meta["joints"])
    assert len(b.get_joints_names()) == len(meta["joints"])
    assert b.nframes == summary["frames"] == len(b.frames)
    assert b.frame_time == pytest.approx(1.0 / meta["rate_hz"], abs=1e-7)

    motion = read_bvh(out)
    assert motion.num_frames == summary["frames"]
    rot_g, pos_g = motion.forward_kinematics()
    hips = list(motion.skeleton.names).index(meta["joints"][meta["root"]])
    hips_pos = pos_g[:, hips]
    # Standing height throughout, and a walk: forward (along the body's facing,
    # the top joint's +Z) at a walking pace.
    assert 0.7 < hips_pos[:, 1].min() and hips_pos[:, 1].max() < 1.1
    facing = quat.rotate(rot_g[:, 0], np.array([0.0, 0.0, 1.0]))
    step = np.diff(hips_pos, axis=0)
    forward_speed = np.sum(step * facing[1:], axis=1).sum() / (len(step) * motion.frame_time)
    assert 0.4 < forward_speed < 2.5, forward_speed
    # Feet stay near the floor, head above the hips.
    names = list(motion.skeleton.names)
    assert pos_g[:, names.index("head"), 1].min() > hips_pos[:, 1].max()
    assert pos_g[:, names.index("leftFoot"), 1].min() > -0.1


def test_sigterm_keeps_every_frame(stack, tmp_path):
    s = stack()
    out = str(tmp_path / "take.bvh")
    proc = _record("-o", out, "--endpoint", s.endpoint, "--json")
    try:
        seen = _wait_partial(out + ".partial", 45, proc)
        before = _motion_lines(out + ".partial")[:seen]
        proc.send_signal(signal.SIGTERM)
        stdout, stderr = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, stderr
    assert "Traceback" not in stderr
    summary = json.loads(stdout)
    assert summary["stopped"] == "signal" and summary["frames"] >= seen
    assert not os.path.exists(out + ".partial")
    b = Bvh(open(out).read())
    assert b.nframes == summary["frames"] == len(b.frames)
    assert _motion_lines(out)[:seen] == [line.rstrip() for line in before]
    assert read_bvh(out).num_frames == summary["frames"]


def test_sigkill_leaves_a_recoverable_partial(stack, tmp_path):
    s = stack()
    out = str(tmp_path / "take.bvh")
    proc = _record("-o", out, "--endpoint", s.endpoint)
    try:
        seen = _wait_partial(out + ".partial", 30, proc)
        proc.send_signal(signal.SIGKILL)
        proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    partial = out + ".partial"
    assert os.path.exists(partial) and not os.path.exists(out)
    # A second recorder refuses to overwrite it and says how to recover it.
    again = subprocess.run([sys.executable, "-m", "gaitcast", "record", "-o", out, "--endpoint", s.endpoint], capture_output=True, text=True, timeout=60)
    assert again.returncode == 78 and "--recover" in again.stderr and "Traceback" not in again.stderr
    done = subprocess.run([sys.executable, "-m", "gaitcast", "record", "--recover", partial, "--json"], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    result = json.loads(done.stdout)
    assert result["path"] == out and result["frames"] >= seen
    assert Bvh(open(out).read()).nframes == result["frames"] == read_bvh(out).num_frames


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def test_no_daemon_is_a_clear_error(tmp_path):
    out = str(tmp_path / "take.bvh")
    proc = subprocess.run([sys.executable, "-m", "gaitcast", "record", "-o", out, "--endpoint", f"tcp://127.0.0.1:{_free_port()}", "--timeout", "1"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 69
    assert "no pose frames" in proc.stderr and "Traceback" not in proc.stderr
    assert proc.stderr.strip().count("\n") == 0, proc.stderr
    assert os.listdir(tmp_path) == []


def test_unwritable_path_is_a_clear_error():
    proc = subprocess.run([sys.executable, "-m", "gaitcast", "record", "-o", "/proc/take.bvh", "--endpoint", "tcp://127.0.0.1:1"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 78, proc.stderr
    assert "cannot write /proc/take.bvh" in proc.stderr and "Traceback" not in proc.stderr


def test_a_restarted_daemon_ends_the_recording(stack, tmp_path):
    """A new session on the same endpoint: the recorder stops appending (exit 1),
    the file holds the first session's frames only."""
    s = stack()
    out = str(tmp_path / "take.bvh")
    proc = _record("-o", out, "--endpoint", s.endpoint, "--timeout", "40", "--json")
    try:
        seen = _wait_partial(out + ".partial", 30, proc)
        s.daemon.stop()
        # The same daemon command on the same port (the fixture stops this one).
        s.daemon = type(s.daemon)("run", ["--serial-url", s.emulator.url, "--bind", s.endpoint, "--control", "", "--subject", "ped01"])
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 1, stderr
    summary = json.loads(stdout)
    assert summary["stopped"] == "stream" and "restarted" in summary["reason"]
    assert summary["frames"] >= seen
    assert read_bvh(out).num_frames == summary["frames"] == Bvh(open(out).read()).nframes
    assert not os.path.exists(out + ".partial")


def test_origin_starts_the_take_at_the_origin_facing_z(stack, tmp_path):
    """``--origin``: the take read back by a third-party parser (bvhio) has a ROOT
    OFFSET under 1 m (zero: the position channels carry the hips' place) and its
    first frame's hips over the origin, facing +Z (the daemon's root has wandered
    off by then), and the walk still goes forward."""
    import bvhio

    s = stack()
    _meta(s.endpoint)
    time.sleep(3)  # let the root walk away from where the daemon started it
    out = str(tmp_path / "origin.bvh")
    proc = _record("-o", out, "--endpoint", s.endpoint, "--frames", "60", "--origin")
    _, stderr = proc.communicate(timeout=90)
    assert proc.returncode == 0, stderr
    bvh = bvhio.readAsBvh(out)
    assert bvh.Root.Name == "hips" and np.linalg.norm(np.array(bvh.Root.Offset)) < 100.0  # centimetres
    first = bvh.Root.Keyframes[0]
    assert abs(first.Position.x) < 0.1 and abs(first.Position.z) < 0.1 and 70 < first.Position.y < 110
    hierarchy = bvhio.readAsHierarchy(out)
    hierarchy.loadPose(0)
    hips = hierarchy.filter("hips")[0]
    assert abs(hips.PositionWorld.x) < 0.1 and abs(hips.PositionWorld.z) < 0.1
    left_foot = hierarchy.filter("leftFoot")[0].PositionWorld
    assert left_foot.x > hips.PositionWorld.x  # facing +Z, the left is +X
    last = bvh.Root.Keyframes[-1].Position
    assert last.z > 30.0, (last.x, last.z)  # two seconds of walking, forward along +Z (cm)
