"""The Python subscriber library against real daemons: many daemons on one socket,
latest-only mode, and a daemon restarting under a connected subscriber."""

import socket
import time

from gaitcast.children import Child
from gaitcast.clients.subscriber import PoseFrame, Subscriber


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_two_daemons_one_subscriber_with_their_own_skeletons(stack):
    a = stack()
    b = stack(daemon_args=("--subject", "ped02"))
    seen = {}
    with Subscriber([a.endpoint, b.endpoint]) as sub:
        for frame in sub.frames(timeout=10):
            seen.setdefault(frame.subject, []).append(frame.seq)
            if min(len(seen.get("ped01", [])), len(seen.get("ped02", []))) >= 30:
                break
        assert sub.skeleton("ped01").joints == sub.skeleton("ped02").joints
        assert sub.counters.missed == 0 and sub.counters.bad == 0
    assert set(seen) == {"ped01", "ped02"}
    for seqs in seen.values():
        assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))


def test_latest_only_returns_the_newest_frame(stack):
    s = stack()
    with Subscriber(s.endpoint) as sub:
        first = next(sub.frames(timeout=10))
        time.sleep(1.0)  # a game loop that was busy for a second
        newest = sub.latest()
        assert set(newest) == {"ped01"}
        frame = newest["ped01"]
        assert isinstance(frame, PoseFrame) and frame.seq >= first.seq + 25
        assert sub.latest() == {} or sub.latest()["ped01"].seq > frame.seq  # nothing stale left behind
        again = sub.latest(wait=1.0)["ped01"]
        assert again.seq > frame.seq and again.missed == 0


def test_a_restarted_daemon_is_picked_up_transparently(emulator):
    emu = emulator()
    endpoint = f"tcp://127.0.0.1:{free_port()}"
    args = ["--serial-url", emu.url, "--bind", endpoint, "--control", "", "--subject", "ped01"]
    daemon = Child("run", args)
    try:
        with Subscriber(endpoint) as sub:
            before = list(sub.frames(timeout=10, count=15))
            assert daemon.stop() == 0
            daemon = Child("run", args)
            # What the first daemon sent while it stopped is still queued here: its
            # frames come first, in order, then the new session's.
            after = []
            for frame in sub.frames(timeout=20):
                if frame.session != before[0].session:
                    after.append(frame)
                    if len(after) == 15:
                        break
                else:
                    assert not after, "a frame of the old session after the new one's"
            assert len(after) == 15 and sub.counters.restarts == 1
            assert sub.counters.missed == 0  # a new session is a new sequence, not a gap
    finally:
        daemon.stop()
