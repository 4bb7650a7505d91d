"""The daemon end to end, all real processes and sockets: emulator on a pty ->
``gaitcast run`` over pyserial -> ZeroMQ on 127.0.0.1 -> subscribers here."""

import json
import subprocess
import sys
import time

import zmq

from gaitcast.clients.subscriber import PoseFrame, Subscriber
from gaitcast.protocol import wire
from gaitcast.protocol.wire import FLAG_RESET, Message


def rss_mb(pid: int) -> float:
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    raise AssertionError("no VmRSS")


def test_three_subscribers_a_stalled_one_and_a_late_joiner(stack):
    s = stack()
    subs = [Subscriber(s.endpoint) for _ in range(3)]
    # A subscriber that never reads, with small queues so the daemon's side fills.
    stalled = zmq.Context.instance().socket(zmq.SUB)
    stalled.setsockopt(zmq.RCVHWM, 10)
    stalled.setsockopt(zmq.RCVBUF, 4096)
    stalled.setsockopt(zmq.LINGER, 0)
    stalled.setsockopt(zmq.SUBSCRIBE, b"gaitcast/")
    stalled.connect(s.endpoint)
    poller = zmq.Poller()
    for sub in subs:
        poller.register(sub.socket, zmq.POLLIN)
    received = [[] for _ in subs]  # (seq, receive time)
    late, late_meta_s = None, None
    start = time.monotonic()
    rss_early = None
    try:
        while time.monotonic() - start < 14:
            for sock, _ in poller.poll(100):
                i = next(k for k, sub in enumerate(subs) if sub.socket is sock)
                out = subs[i]._handle(sock.recv_multipart())
                if isinstance(out, PoseFrame):
                    received[i].append((out.seq, time.monotonic()))
            elapsed = time.monotonic() - start
            if rss_early is None and elapsed > 4:
                rss_early = rss_mb(s.daemon.process.pid)
            if late is None and elapsed > 6:
                late, joined = Subscriber(s.endpoint), time.monotonic()
            if late is not None and late_meta_s is None:
                out = late.receive(timeout=0)
                if isinstance(out, Message) and out.kind == "meta":
                    late_meta_s = time.monotonic() - joined
                elif time.monotonic() - joined > 3:
                    late_meta_s = float("inf")
        rss_late = rss_mb(s.daemon.process.pid)
    finally:
        for sub in subs:
            sub.close()
        stalled.close(0)
        if late is not None:
            late.close()
    for got, sub in zip(received, subs):
        seqs = [q for q, _ in got]
        assert sub.counters.missed == 0 and sub.counters.bad == 0
        assert seqs == list(range(seqs[0], seqs[0] + len(seqs))), "contiguous seq"
        # 30 Hz plus or minus one frame per second, over the last 8 s.
        window = [t for _, t in got if t > start + 6]
        rate = (len(window) - 1) / (window[-1] - window[0])
        assert 29.0 <= rate <= 31.0, rate
    # All three saw the same frames (the stalled one slowed nobody down).
    assert received[0][-1][0] - received[1][-1][0] in (-1, 0, 1)
    assert late_meta_s is not None and late_meta_s < 1.5
    assert rss_late - rss_early < 10.0, (rss_early, rss_late)


def test_sigterm_stops_within_a_second_with_exit_0(stack):
    s = stack()
    with Subscriber(s.endpoint) as sub:
        assert len(list(sub.frames(timeout=10, count=10))) == 10
    t0 = time.monotonic()
    s.daemon.process.terminate()
    code = s.daemon.process.wait(timeout=5)
    assert time.monotonic() - t0 < 1.0
    assert code == 0


def test_sensor_unplugged_and_back_the_daemon_keeps_publishing(stack):
    # Unplugged 8 s after the emulator starts: after the daemon is streaming, even
    # when its kernels compile from an empty numba cache (about 3 s here, as in
    # CI's wheel pass), else it connects after the sensor is back and sees no fault.
    s = stack(emulator_args=("--vanish-after", "8", "--vanish-for", "2"))
    states, poses = [], []
    with Subscriber(s.endpoint) as sub:
        deadline = time.monotonic() + 35
        while time.monotonic() < deadline and not (len(poses) > 60 and poses[-1].fields["epoch"] >= 1):
            out = sub.receive(timeout=0.5)
            if isinstance(out, PoseFrame):
                poses.append(out)
            elif isinstance(out, Message) and out.kind == "status":
                states.append(out["state"])
        assert sub.counters.missed == 0
    assert "streaming" in states and set(states) - {"streaming", "connecting"}, states
    seqs = [p.seq for p in poses]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))
    after = [p for p in poses if p.fields["epoch"] >= 1]
    assert after, "frames after the reconnect"
    assert after[0].fields["flags"] & FLAG_RESET
    assert s.daemon.process.poll() is None


def test_bad_config_exits_78_naming_the_key(tmp_path):
    config = tmp_path / "bad.toml"
    config.write_text('subject = "ped07"\n[publish]\nbind = ["tcp://127.0.0.1:5555"]\nsendhwm = 10\n')
    r = subprocess.run([sys.executable, "-m", "gaitcast", "run", "--config", str(config)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 78
    assert "publish.sendhwm: unknown key" in r.stderr and "Traceback" not in r.stderr


def test_check_config_prints_the_effective_configuration(tmp_path):
    config = tmp_path / "ped07.toml"
    config.write_text('subject = "ped07"\n[sensor]\nurl = "/dev/gaitcast/ABC"\n[runtime]\nfoot_cleanup = true\n')
    r = subprocess.run(
        [sys.executable, "-m", "gaitcast", "run", "--config", str(config), "--rate", "400", "--firmware", "3", "--check-config", "--json"],
        capture_output=True, text=True, timeout=60,
    )
    assert r.returncode == 0, r.stderr
    effective = json.loads(r.stdout)
    assert effective["subject"] == "ped07" and effective["sensor"] == {"url": "/dev/gaitcast/ABC", "rate_hz": 400.0, "stall_timeout_s": 1.0, "firmware": "3"}
    assert effective["runtime"]["foot_cleanup"] is True and effective["publish"]["bind"] == ["tcp://127.0.0.1:5555"]


def test_demo_headless_json_summary():
    r = subprocess.run(
        [sys.executable, "-m", "gaitcast", "demo", "--headless", "--duration", "6", "--json"], capture_output=True, text=True, timeout=180,
    )
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout)
    assert summary["frames"] > 120 and 29.0 <= summary["rate_hz"] <= 31.0
    assert 0 < summary["latency_ms_p50"] <= summary["latency_ms_p99"]
    # The default model's learned estimator names this walk's phases poorly (README,
    # "How good": its phase head learnt little on the CMU frames outside any
    # segment); the HMM's phases on it are tested in test_runtime.
    assert summary["phases_seen"] and all("/" in p for p in summary["phases_seen"]) and summary["missed"] == 0


def test_tap_json_lines(stack):
    s = stack()
    r = subprocess.run(
        [sys.executable, "-m", "gaitcast", "tap", "--endpoint", s.endpoint, "--count", "20", "--json"], capture_output=True, text=True, timeout=60,
    )
    assert r.returncode == 0, r.stderr
    lines = [json.loads(line) for line in r.stdout.splitlines()]
    assert len(lines) == 20 and [x["seq"] for x in lines] == list(range(lines[0]["seq"], lines[0]["seq"] + 20))
    assert len(lines[0]["rotations"]) == 21 and lines[0]["subject"] == "ped01" and "phase_name" in lines[0]
    assert "tap: 20 poses, 0 missed" in r.stderr


def test_meta_comes_with_every_subscription(stack):
    """XPUB: each new subscriber gets meta at once, not only the topic's first."""
    s = stack()
    with Subscriber(s.endpoint):
        times = []
        for _ in range(3):
            with Subscriber(s.endpoint) as sub:
                t0 = time.monotonic()
                while True:
                    out = sub.receive(timeout=2)
                    assert out is not None
                    if isinstance(out, Message) and out.kind == "meta":
                        times.append(time.monotonic() - t0)
                        assert out.fields["root"] == 0 and out.fields["joints"][0] == "hips" and out.fields["v"] == wire.VERSION
                        break
    assert max(times) < 0.2, times  # the periodic copy alone: 0.5 s on average


def test_a_port_in_use_exits_69_and_a_bad_model_78(stack, tmp_path):
    s = stack()
    busy = subprocess.run(
        [sys.executable, "-m", "gaitcast", "run", "--serial-url", s.emulator.url, "--bind", s.endpoint], capture_output=True, text=True, timeout=120,
    )
    assert busy.returncode == 69 and "cannot bind" in busy.stderr and "Traceback" not in busy.stderr
    broken = tmp_path / "broken.gcm"
    broken.write_bytes(b"not a model")
    bad = subprocess.run([sys.executable, "-m", "gaitcast", "run", "--model", str(broken)], capture_output=True, text=True, timeout=60)
    assert bad.returncode == 78 and "model.path" in bad.stderr and "Traceback" not in bad.stderr


def test_a_firmware_3_sensor_is_detected_and_streams_poses(stack):
    """The same daemon on a firmware 3 sensor (Yost's API underneath): poses at
    30 Hz, and meta names the sensor's 64-bit serial."""
    s = stack(emulator_args=("--firmware", "3"))
    poses, serial = [], None
    with Subscriber(s.endpoint) as sub:
        end = time.monotonic() + 8
        while time.monotonic() < end and (len(poses) < 60 or not serial):
            out = sub.receive(timeout=1)
            if isinstance(out, PoseFrame):
                poses.append(out.seq)
            elif isinstance(out, Message) and out.kind == "meta":
                serial = out.fields["sensor_serial"] or serial
    assert len(poses) >= 60 and poses == list(range(poses[0], poses[0] + len(poses)))
    assert serial == "110000001234ABCD"


def _first_topics(endpoint: str, joiners: int, prefix: bytes = b"gaitcast/") -> list[bytes]:
    """Connect ``joiners`` raw SUB sockets one after another to a live stream and
    return the topic of each one's first message."""
    ctx = zmq.Context.instance()
    firsts = []
    for _ in range(joiners):
        sub = ctx.socket(zmq.SUB)
        sub.setsockopt(zmq.LINGER, 0)
        sub.setsockopt(zmq.SUBSCRIBE, prefix)
        sub.connect(endpoint)
        try:
            assert sub.poll(3000), "no message within 3 s"
            firsts.append(sub.recv_multipart()[0])
        finally:
            sub.close()
    return firsts


def test_a_late_joiners_first_message_is_the_meta(stack):
    """XPUB_MANUAL: a subscription takes effect only when the daemon applies it,
    and the meta goes out right then, so no pose can overtake it (in automatic
    mode a late joiner's first message was a pose 1-2 ms before the meta)."""
    s = stack()
    with Subscriber(s.endpoint) as first:  # wait until the stream flows
        deadline = time.monotonic() + 20
        while not isinstance(first.receive(timeout=0.5), PoseFrame):
            assert time.monotonic() < deadline, "no pose within 20 s"
        firsts = _first_topics(s.endpoint, 12)
        firsts += _first_topics(s.endpoint, 4, prefix=b"gaitcast/ped01/")
    assert firsts == [b"gaitcast/ped01/meta"] * 16


def test_bench_runs_from_the_checkout_root(project_root):
    """The installed ``gaitcast bench`` started in the checkout's root: its warm-up
    children (``python -P -c``) import the installed package, not the checkout's
    ``gaitcast/`` folder (which, after a regular install, has no ``models``). CI
    runs this against the wheel too. One row per bundled model, and the machine's own tail."""
    from pathlib import Path

    script = Path(sys.executable).parent / "gaitcast"
    out = subprocess.run([str(script), "bench", "--bundled-only", "--frames", "30", "--json"], cwd=project_root,
                         capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    report = json.loads(out.stdout)
    assert [(r["model"], r["estimator"]) for r in report["bundled"]] == [("default", "hmm"), ("default", "learned"), ("bandai-nc", "hmm")]
    assert all(0 < r["p50_us"] <= r["p99_us"] and r["states"] > 10_000 for r in report["bundled"])
    assert report["warmup_s"]["cold"] > 0 and report["warmup_s"]["cached"] > 0 and report["inference"] == []
    machine = report["machine"]  # the machine's own tail on constant work, beside the rows
    assert 0 < machine["p50_us"] <= machine["p99_us"] and abs(machine["p99_over_p50"] - machine["p99_us"] / machine["p50_us"]) < 0.02


def test_the_status_carries_the_latency_budget(stack):
    """``status.stage_ms_*``: per stage of a frame's way out, queue, decimate,
    inference, encode, send; together about the latency the daemon reports."""
    s = stack()
    with Subscriber(s.endpoint) as sub:
        deadline = time.monotonic() + 30
        status = None
        while time.monotonic() < deadline:
            out = sub.receive(timeout=0.5)
            if isinstance(out, Message) and out.kind == "status" and out["frames"] >= 90:
                status = out.fields
                break
    assert status is not None, "no status after 90 frames"
    p50, p99 = status["stage_ms_p50"], status["stage_ms_p99"]
    assert list(p50) == list(p99) == ["queue", "decimate", "inference", "encode", "send"]
    assert all(0 <= p50[k] <= p99[k] for k in p50)
    assert p50["inference"] == status["inference_ms_p50"] and p50["inference"] > 0
    total = sum(p50.values())
    assert 0.5 * status["latency_ms_p50"] <= total <= 1.5 * status["latency_ms_p50"] + 0.2, (p50, status["latency_ms_p50"])
