"""The Node.js example client (``clients/js``) against a real daemon and against bad input.

Needs ``node`` and ``npm`` on PATH (skipped with the reason otherwise). The
client's dependencies are installed with ``npm ci`` from its lock file once per
lock-file hash (the ``npm_modules`` fixture of conftest.py); each test runs a
fresh copy of ``clients/js`` whose ``node_modules`` links to that cache.
"""

from __future__ import annotations

import contextlib
import json
import math
import re
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

import msgpack
import pytest
import zmq

from gaitcast.clients.subscriber import PoseFrame, Subscriber
from gaitcast.protocol import wire

ROOT = Path(__file__).resolve().parents[2]
CLIENT = ROOT / "clients" / "js"
NODE, NPM = shutil.which("node"), shutil.which("npm")

pytestmark = pytest.mark.skipif(
    NODE is None or NPM is None,
    reason=f"the JS client test needs node and npm on PATH (node: {NODE or 'not found'}, npm: {NPM or 'not found'})",
)

SUMMARY = re.compile(r"frames (\d+), gaps (\d+) \((\d+) frames missed\), bad (\d+), before meta (\d+), duplicates (\d+), restarts (\d+)")
LOAD_CHECK = "Promise.all([import('zeromq'), import('@msgpack/msgpack')]).then(([z]) => console.log('libzmq', z.version))"


@pytest.fixture(scope="module")
def node_modules(npm_modules) -> Path:
    """The client's installed ``node_modules`` (cached per lock file, node version and platform)."""
    return npm_modules(CLIENT, LOAD_CHECK)


@pytest.fixture
def client(tmp_path, node_modules) -> Path:
    """A fresh copy of clients/js (sources only) with the cached node_modules linked in."""
    work = tmp_path / "js"
    shutil.copytree(CLIENT, work, ignore=shutil.ignore_patterns("node_modules"))
    (work / "node_modules").symlink_to(node_modules, target_is_directory=True)
    return work


class Client:
    """``node subscriber.mjs ARGS`` in ``folder``; its output goes to files (a pipe
    nobody reads while the test is busy would fill and stall the client)."""

    def __init__(self, folder: Path, *args: str) -> None:
        self.out = tempfile.TemporaryFile(mode="w+")
        self.err = tempfile.TemporaryFile(mode="w+")
        self.proc = subprocess.Popen([NODE, "subscriber.mjs", *args], cwd=folder, stdout=self.out, stderr=self.err, text=True)

    def running(self) -> bool:
        return self.proc.poll() is None

    def stderr(self) -> str:
        self.err.seek(0)
        return self.err.read()

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()

    def finish(self, timeout: float) -> tuple[int, list[dict], str]:
        """Wait for the client; (exit code, its JSON lines, its stderr). Killed on timeout."""
        try:
            self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.kill()
            pytest.fail(f"the JS client did not finish within {timeout} s; stderr:\n{self.stderr()[-3000:]}")
        self.out.seek(0)
        lines = [json.loads(line) for line in self.out.read().splitlines() if line.strip()]
        return self.proc.returncode, lines, self.stderr()


def summary(stderr: str) -> dict[str, int]:
    m = SUMMARY.search(stderr.strip().splitlines()[-1] if stderr.strip() else "")
    assert m, f"no summary line at the end of stderr:\n{stderr[-2000:]}"
    return dict(zip(("frames", "gaps", "missed", "bad", "before_meta", "duplicates", "restarts"), map(int, m.groups())))


def check_poses(poses: list[dict], joints: int, phases: list[str]) -> None:
    for session in {p["session"] for p in poses}:
        seqs = [p["seq"] for p in poses if p["session"] == session]
        assert all(b > a for a, b in zip(seqs, seqs[1:])), f"seq of session {session} not strictly increasing: {seqs}"
    for p in poses:
        assert p["phase_name"] in phases, p["phase_name"]
        assert len(p["rotations"]) == joints, (p["seq"], len(p["rotations"]))
        for q in p["rotations"]:
            assert len(q) == 4 and abs(math.sqrt(sum(v * v for v in q)) - 1.0) < 1e-3, (p["seq"], q)


def test_js_client_reads_a_live_daemon(stack, client):
    st = stack()
    with Subscriber(st.endpoint) as reference:
        meta = None
        deadline = time.monotonic() + 30
        while meta is None and time.monotonic() < deadline:
            out = reference.receive(timeout=1.0)
            if isinstance(out, wire.Message) and out.kind == "meta":
                meta = out.fields
        assert meta is not None, "no meta from the daemon within 30 s"

        # The reference subscriber records every frame while the JS client runs,
        # so the JS decoding can be compared value for value.
        js = Client(client, "--endpoint", st.endpoint, "--count", "30", "--json")
        try:
            expected: dict[int, PoseFrame] = {}
            deadline = time.monotonic() + 60
            while js.running() and time.monotonic() < deadline:
                out = reference.receive(timeout=0.1)
                if isinstance(out, PoseFrame):
                    expected[out.seq] = out
            code, lines, err = js.finish(timeout=5)
        finally:
            js.kill()

    assert code == 0, err[-3000:]
    poses = [line for line in lines if line["kind"] == "pose"]
    metas = [line for line in lines if line["kind"] == "meta"]
    assert len(poses) == 30, f"{len(poses)} pose lines:\n{err[-2000:]}"
    assert metas and metas[0]["joints"] == meta["joints"] and metas[0]["phases"] == meta["phases"]
    assert metas[0]["parents"] == meta["parents"] and metas[0]["session"] == meta["session"]
    assert metas[0]["humanoid"] == meta["humanoid"] == meta["joints"]  # the canonical body's VRM humanoid names
    check_poses(poses, len(meta["joints"]), meta["phases"])
    assert all(p["subject"] == "ped01" and p["session"] == meta["session"] for p in poses)

    common = [p for p in poses if p["seq"] in expected]
    assert len(common) >= 20, f"the reference subscriber saw only {len(common)} of the client's frames"
    for p in common:
        ref = expected[p["seq"]]
        assert [v for q in p["rotations"] for v in q] == list(ref.rotations), p["seq"]  # float32 -> double exactly
        assert p["phase_name"] == ref.phase_name and p["confidence"] == ref.confidence
        assert p["root_position"] == ref.fields["root_position"]

    s = summary(err)
    assert s["frames"] == 30 and s["bad"] == 0, s


# --- bad input from a fake daemon ------------------------------------------

SUBJECT = "ped07"
JOINTS = ["Hips", "Spine", "Head", "UpperLeg_L", "LowerLeg_L", "UpperLeg_R", "LowerLeg_R"]
PHASES = ["walk/a", "walk/b", "walk/c"]


def fake_meta(session: str) -> dict:
    return {
        "subject": SUBJECT, "session": session, "rate_hz": 30, "joints": JOINTS,
        "parents": [-1, 0, 1, 0, 3, 0, 5], "offsets": [[0.0, 0.9, 0.0]] + [[0.0, -0.4, 0.0]] * 6, "root": 0,
        "phases": PHASES, "added_in_a_later_version": {"x": 1},  # unknown fields are ignored
    }


def quaternions(seq: int) -> list[float]:
    """Unit quaternions that differ per joint and frame (w, x, y, z flat)."""
    out = []
    for j in range(len(JOINTS)):
        a = 0.01 * seq + 0.3 * j
        out += (math.cos(a), 0.6 * math.sin(a), 0.0, 0.8 * math.sin(a))
    return out


T0_NS = 1_797_000_000_123_456_789
"""A wall-clock time in 2026, in ns: not representable as a double (rounds to ...456,768)."""


def capture_ns(seq: int) -> int:
    return T0_NS + 33_333_333 * seq + 1  # odd: a rounded value could not match


def fake_pose(seq: int, session: str, joints: int = len(JOINTS)) -> dict:
    return {
        "seq": seq, "session": session, "rot": wire.pack_floats(quaternions(seq)[: 4 * joints]),
        "root_position": [0.1 * seq, 0.9, 0.0], "phase": seq % len(PHASES), "confidence": 0.75,
        "posterior": wire.pack_floats([0.2, 0.3, 0.5]), "t_capture_ns": capture_ns(seq),
        "t_sample_ns": capture_ns(seq) - 20_000_001, "later_field": [1, 2],
    }


@contextlib.contextmanager
def fake_daemon(folder: Path, *args: str):
    """The JS client subscribed to an XPUB socket of the test's own; yields the
    socket, the client and its subscription message once it has arrived (PUB drops
    what it sends before a subscriber's subscription arrives)."""
    ctx = zmq.Context()
    pub = ctx.socket(zmq.XPUB)
    pub.setsockopt(zmq.LINGER, 0)
    port = pub.bind_to_random_port("tcp://127.0.0.1")
    js = Client(folder, "--endpoint", f"tcp://127.0.0.1:{port}", *args)
    try:
        if not pub.poll(30_000):
            pytest.fail(f"no subscription from the JS client within 30 s: {js.stderr()[-2000:]}")
        yield pub, js, pub.recv()
    finally:
        js.kill()
        pub.close(0)
        ctx.term()


def test_js_client_survives_bad_input(client):
    with fake_daemon(client, "--subject", SUBJECT, "--count", "30", "--json") as (pub, js, subscription):
        assert subscription == b"\x01gaitcast/" + SUBJECT.encode() + b"/"

        topic = wire.topic(SUBJECT, "pose")
        session = "fake0001"
        good = wire.encode(SUBJECT, "pose", fake_pose(1, session))[1]
        rot_last = {"v": 1, "seq": 1, "session": session, "rot": wire.pack_floats(quaternions(1))}
        cut_in_rot = msgpack.packb(rot_last, use_bin_type=True)[:-10]
        bad = [
            [topic, b"\xc1\xff\x00 not msgpack"],                                            # garbled
            [topic, msgpack.packb({**msgpack.unpackb(good), "v": 2}, use_bin_type=True)],  # another major version
            [topic, cut_in_rot],                                                            # payload cut inside rot
            [topic, msgpack.packb([1, 2, 3])],                                              # not a map
            [topic, good, b"extra frame"],                                                  # three frames
            [b"gaitcast/" + SUBJECT.encode() + b"/nonsense", good],                        # unknown kind
        ]
        for frames in bad:
            pub.send_multipart(frames)
        pub.send_multipart(wire.encode(SUBJECT, "meta", fake_meta(session)))
        pub.send_multipart(wire.encode(SUBJECT, "pose", fake_pose(2, session, joints=len(JOINTS) - 1)))  # rot one joint short
        pub.send_multipart(wire.encode("ped99", "pose", fake_pose(3, session)))  # another subject: filtered out
        # 30 good frames: session A seq 120..136 without 125 (a gap of one) and with
        # 130 twice (a duplicate), then a restarted daemon (session B, new meta) from 0.
        # Crossing seq 127 -> 128 moves rot by a byte in the payload, so the float32
        # data sits at different alignments.
        sent = [(session, s) for s in range(120, 137) if s != 125] + [("fake0002", s) for s in range(14)]
        for sess, s in sent:
            if sess == "fake0002" and s == 0:
                pub.send_multipart(wire.encode(SUBJECT, "meta", fake_meta(sess)))
            for _ in range(2 if s == 130 else 1):
                pub.send_multipart(wire.encode(SUBJECT, "pose", fake_pose(s, sess)))
            time.sleep(0.002)
        code, lines, err = js.finish(timeout=30)

    assert code == 0, err[-3000:]
    poses = [line for line in lines if line["kind"] == "pose"]
    assert [(p["session"], p["seq"]) for p in poses] == sent
    assert [m["session"] for m in lines if m["kind"] == "meta"] == [session, "fake0002"]
    check_poses(poses, len(JOINTS), PHASES)
    assert [int(p["t_capture_ns"]) for p in poses] == [capture_ns(s) for _, s in sent]  # 64-bit ints exact
    assert [int(p["t_sample_ns"]) for p in poses] == [capture_ns(s) - 20_000_001 for _, s in sent]
    for p in poses:
        expected = wire.floats(wire.pack_floats(quaternions(p["seq"])))
        assert [v for q in p["rotations"] for v in q] == list(expected), p["seq"]
        assert p["phase_name"] == PHASES[p["seq"] % len(PHASES)]
        assert p["missed"] == (1 if (p["session"], p["seq"]) == (session, 126) else 0), p
    s = summary(err)
    assert s["bad"] >= 3 and s["bad"] == len(bad) + 1, s
    assert (s["frames"], s["gaps"], s["missed"], s["duplicates"], s["restarts"]) == (30, 1, 1, 1, 1), s
    assert "version 2" in err and "not msgpack" in err, err


def test_js_client_reads_the_v1_fixture_files(client, fixtures):
    """The v1 fixtures every decoder must keep reading (tests/fixtures/wire_v1),
    sent byte for byte: good ones decoded as Python decodes them, bad ones skipped."""
    v1 = {p.stem: msgpack.unpackb(p.read_bytes()) for p in (fixtures / "wire_v1").glob("*.msgpack")}
    with fake_daemon(client, "--count", "2", "--json") as (pub, js, _):
        for name in ("meta", "bad_pose_v2", "bad_pose_garbled", "bad_pose_short_rot", "pose_future", "pose", "pose_minimal"):
            pub.send_multipart(v1[name])
        code, lines, err = js.finish(timeout=30)
    assert code == 0, err[-3000:]
    poses = [line for line in lines if line["kind"] == "pose"]
    assert len(poses) == 2
    expected = wire.decode(v1["pose"])
    meta = wire.decode(v1["meta"])
    first, minimal = poses
    assert first["seq"] == expected["seq"] and first["phase_name"] == meta["phases"][expected["phase"]]
    assert [v for q in first["rotations"] for v in q] == list(wire.floats(expected["rot"]))
    assert first["confidence"] == expected["confidence"] and first["root_position"] == expected["root_position"]
    assert minimal["seq"] == expected["seq"] and len(minimal["rotations"]) == len(meta["joints"])
    s = summary(err)
    assert (s["bad"], s["duplicates"], s["restarts"]) == (3, 1, 1), s  # pose repeats pose_future's seq; minimal has no session
