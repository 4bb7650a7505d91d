"""``gaitcast lsl`` end to end, every part real: emulator -> ``gaitcast run`` ->
ZeroMQ -> the ``gaitcast lsl`` bridge (a subprocess) -> LSL -> an inlet in a
process of its own, which resolves the stream once, by type ``MoCap``, and never
again: it follows a daemon restart (the same outlet) and a bridge restart (a new
outlet with the same ``source_id``, which LSL's inlet recovery finds)."""

import json
import os
import queue
import subprocess
import sys
import threading
import time

import numpy as np
import pylsl

from gaitcast.children import Child
from gaitcast.clients import lsl_outlet
from gaitcast.clients.subscriber import Subscriber
from gaitcast.protocol.wire import Message

# Unique per run: another LSL test on the network must not be taken for ours.
SUBJECT = f"lsl{os.getpid()}"

# The inlet process: resolve by type once, report the full info, then pull and
# report progress until told to stop; then every sample's timestamp, receive time
# (both on this host's LSL clock), worst quaternion norm error and tail channels.
INLET = r"""
import json, select, sys, time
import numpy as np
import pylsl

name = sys.argv[1]
def say(**kw):
    print(json.dumps(kw), flush=True)

deadline = time.monotonic() + 30
stream = None
while stream is None and time.monotonic() < deadline:
    stream = next((s for s in pylsl.resolve_byprop("type", "MoCap", minimum=1, timeout=2.0) if s.name() == name), None)
if stream is None:
    say(error="no MoCap stream named " + name)
    sys.exit(1)
inlet = pylsl.StreamInlet(stream, max_buflen=60, recover=True)
info = inlet.info(timeout=10)
say(info=dict(name=info.name(), type=info.type(), channel_count=info.channel_count(), nominal_srate=info.nominal_srate(),
              source_id=info.source_id(), labels=info.get_channel_labels(), types=info.get_channel_types(),
              units=info.get_channel_units()),
    tc=inlet.time_correction(timeout=10))
joints = (info.channel_count() - 8) // 4
rows, reported = [], 0.0
while not select.select([sys.stdin], [], [], 0)[0]:
    sample, ts = inlet.pull_sample(timeout=0.1)
    if ts is not None:
        q = np.asarray(sample[: 4 * joints]).reshape(joints, 4)
        rows.append([ts, pylsl.local_clock(), float(np.abs(np.linalg.norm(q, axis=1) - 1).max()), *sample[4 * joints :]])
    if time.monotonic() - reported > 0.2:
        reported = time.monotonic()
        say(n=len(rows))
end = inlet.info(timeout=10)
say(rows=rows, tc_end=inlet.time_correction(timeout=10), source_id_end=end.source_id())
"""


class Inlet:
    """The inlet process; its JSON lines arrive in a queue (a thread reads them)."""

    def __init__(self, name: str, log) -> None:
        self.log = log
        self.process = subprocess.Popen([sys.executable, "-c", INLET, name], stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=log, text=True)
        self.lines: queue.Queue = queue.Queue()
        self.n = 0
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.process.stdout:
            self.lines.put(json.loads(line))

    def next(self, timeout: float) -> dict:
        try:
            msg = self.lines.get(timeout=timeout)
        except queue.Empty:
            raise AssertionError(f"the inlet said nothing for {timeout} s:\n{self.tail()}") from None
        assert "error" not in msg, msg
        self.n = msg.get("n", self.n)
        return msg

    def wait_samples(self, n: int, timeout: float) -> float:
        """Until the inlet has ``n`` samples; returns the seconds it took."""
        t0 = time.monotonic()
        while self.n < n:
            assert time.monotonic() - t0 < timeout, f"{self.n} of {n} samples after {timeout} s:\n{self.tail()}"
            self.next(timeout)
        return time.monotonic() - t0

    def finish(self) -> dict:
        self.process.stdin.write("stop\n")
        self.process.stdin.flush()
        while True:
            msg = self.next(20)
            if "rows" in msg:
                self.process.wait(timeout=10)
                return msg

    def tail(self) -> str:
        self.log.flush()
        self.log.seek(0)
        return "".join(self.log.readlines()[-10:])

    def kill(self) -> None:
        if self.process.poll() is None:
            self.process.kill()
            self.process.wait()


def serial_meta(endpoint: str) -> dict:
    """The subject's meta once it names its sensor."""
    with Subscriber(endpoint) as sub:
        deadline = time.monotonic() + 15
        while time.monotonic() < deadline:
            out = sub.receive(timeout=1)
            if isinstance(out, Message) and out.kind == "meta" and out["sensor_serial"]:
                return out.fields
    raise AssertionError("no meta with a sensor serial in 15 s")


def outlets_made(bridge: Child) -> int:
    return sum("outlet 'gaitcast " in line for line in bridge.tail(200).splitlines())


def test_one_stream_per_subject_through_daemon_and_bridge_restarts(stack, started, tmp_path):
    t_test = time.monotonic()
    s = stack(daemon_args=("--subject", SUBJECT))
    bridge_args = ["--connect", s.endpoint, "--subject", SUBJECT]
    bridge = started(Child)("lsl", bridge_args)
    meta = serial_meta(s.endpoint)
    log = open(tmp_path / "inlet.log", "w+")
    inlet = Inlet(f"gaitcast {SUBJECT}", log)
    try:
        first = inlet.next(timeout=40)
        info = first["info"]
        expected = lsl_outlet.channels(meta["joints"], meta["root"])
        assert (info["name"], info["type"], info["nominal_srate"]) == (f"gaitcast {SUBJECT}", "MoCap", 30.0)
        assert info["channel_count"] == 4 * 21 + 8 == len(expected)
        assert info["labels"] == [c.label for c in expected] and info["labels"][:4] == ["hips_w", "hips_x", "hips_y", "hips_z"]
        assert info["types"][84:87] == ["PositionX", "PositionY", "PositionZ"] and info["units"][84] == "meters"
        assert info["source_id"] == meta["sensor_serial"] == "1234ABCD"
        assert abs(first["tc"]) < 0.1, first["tc"]

        # 10 s of pulling, from the first sample on.
        inlet.wait_samples(1, timeout=15)
        inlet.wait_samples(330, timeout=20)

        # (a) The daemon restarts (a new session): the same outlet, the same inlet.
        n_a = inlet.n
        t_a = pylsl.local_clock()
        assert s.daemon.stop() == 0
        s.daemon = Child("run", ["--serial-url", s.emulator.url, "--bind", s.endpoint, "--control", "", "--subject", SUBJECT])
        resumed_a = inlet.wait_samples(n_a + 90, timeout=30)
        assert outlets_made(bridge) == 1, bridge.tail()

        # (b) The bridge restarts: a new outlet, the same source_id, the inlet recovers.
        n_b = inlet.n
        assert bridge.stop() == 0
        t_b = pylsl.local_clock()
        bridge = started(Child)("lsl", bridge_args)
        resumed_b = inlet.wait_samples(n_b + 90, timeout=30)
        assert outlets_made(bridge) == 1, bridge.tail()
        final = inlet.finish()
    finally:
        inlet.kill()
        log.close()

    rows = np.array(final["rows"])
    ts, received = rows[:, 0], rows[:, 1]
    window = (received >= received[0]) & (received < received[0] + 10.0)
    in_10s = int(window.sum())
    stamped_10s = int(((ts >= ts[0]) & (ts < ts[0] + 10.0)).sum())
    lag = received[window] - ts[window]
    gap_a = np.diff(received[(received > t_a - 1) & (received < t_b)]).max()  # no samples while the daemon restarts
    gap_b = np.diff(received[received > t_b - 1]).max()  # nor while the bridge restarts and the inlet recovers
    print(f"\n10 s: {in_10s} samples received, {stamped_10s} stamped; receive - timestamp {1e3 * lag.min():.2f}..{1e3 * lag.max():.2f} ms, "
          f"median {1e3 * np.median(lag):.2f}; time_correction {first['tc']:.2e} s, at the end {final['tc_end']:.2e} s; "
          f"gaps of {gap_a:.1f} s at the daemon restart, {gap_b:.1f} s at the bridge restart (90 samples after {resumed_a:.1f}, "
          f"{resumed_b:.1f} s); "
          f"{len(rows)} samples; wall time {time.monotonic() - t_test:.1f} s")
    assert 297 <= in_10s <= 303 and 297 <= stamped_10s <= 303, (in_10s, stamped_10s)
    assert np.all(np.diff(ts) > 0), "timestamps strictly increasing, across both restarts"
    # On one host the stamp is the capture time: before the receipt, by the pipeline's
    # few ms (a loaded CI machine may hold a sample back now and then).
    assert 0 < lag.min() and np.median(lag) < 0.03 and lag.max() < 0.5, (lag.min(), np.median(lag), lag.max())
    assert abs(final["tc_end"]) < 0.1
    # The values are poses: unit quaternions, a standing hips height, probabilities.
    norm_error, root_y, phase, confidence, contacts = rows[:, 2], rows[:, 4], rows[:, 7], rows[:, 8], rows[:, 9:11]
    assert norm_error.max() < 1e-3 and 0.5 < root_y.min() and root_y.max() < 1.3
    assert np.all(phase == np.round(phase)) and phase.min() >= -1 and len(set(phase)) > 3  # it walks through phases
    assert 0 <= confidence.min() and confidence.max() <= 1 and 0 <= contacts.min() and contacts.max() <= 1
    # Samples came after each restart into the one inlet: after (b) from the second
    # bridge process's outlet, the first one having exited.
    assert (received > t_a).sum() >= 60 and (received > t_b).sum() >= 60
    assert final["source_id_end"] == "1234ABCD"
