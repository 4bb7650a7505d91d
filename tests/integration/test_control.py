"""The control channel and CURVE, against a real daemon: heading reset, model
reload (a bad file leaves the old model), bad requests answered, and with CURVE on
an unauthorised client gets nothing."""

import json
import math
import subprocess
import sys

import zmq

from gaitcast.clients.cmd_control import request
from gaitcast.clients.subscriber import Subscriber
from gaitcast.errors import UnavailableError
from gaitcast.protocol.wire import FLAG_RESET


def next_pose(sub, timeout=10.0):
    frame = next(sub.frames(timeout=timeout, count=1), None)
    assert frame is not None, "no pose"
    return frame


def test_reset_heading_reload_and_bad_requests(stack, tmp_path):
    s = stack()
    with Subscriber(s.endpoint) as sub:
        before = next_pose(sub)
        reply = request(s.control, {"command": "reset-heading", "heading": 1.0, "position": [1.0, 0.0, 2.0]})
        assert reply["ok"] and reply["heading"] == 1.0
        frame = next_pose(sub)
        while not frame.fields["flags"] & FLAG_RESET:
            frame = next_pose(sub)
        assert frame.fields["epoch"] == before.fields["epoch"] + 1
        x, _, z = frame.fields["root_position"]
        assert math.hypot(x - 1.0, z - 2.0) < 0.1 and abs(frame.fields["heading"] - 1.0) < 0.1

        broken = tmp_path / "broken.gcm"
        broken.write_bytes(b"GCM\x00 not really")
        reply = request(s.control, {"command": "reload-model", "path": str(broken)}, timeout=30)
        assert not reply["ok"] and "reload-model" in reply["error"]
        seq = next_pose(sub).seq
        reply = request(s.control, {"command": "reload-model"}, timeout=60)
        assert reply["ok"] and reply["states"] > 1000, reply
        after = [next_pose(sub) for _ in range(30)]
        assert [f.seq for f in after] == list(range(after[0].seq, after[0].seq + 30)) and after[0].seq > seq
        swapped = [f for f in after if f.fields["flags"] & FLAG_RESET]  # the new model's first frame
        assert len(swapped) == 1 and swapped[0].fields["epoch"] == frame.fields["epoch"] + 1
        assert sub.counters.missed == 0

        status = request(s.control, {"command": "status"})
        assert status["ok"] and status["state"] == "streaming" and status["frames"] > 0
        assert request(s.control, {"command": "fly"})["error"].startswith("unknown command 'fly'")
        assert not request(s.control, {"command": "reset-heading", "position": [1, 2]})["ok"]
        raw = zmq.Context.instance().socket(zmq.REQ)
        raw.setsockopt(zmq.LINGER, 0)
        raw.connect(s.control)
        raw.send(b"\xff not json")
        assert raw.poll(5000) and json.loads(raw.recv())["error"] == "request is not JSON"
        raw.close(0)
    assert s.daemon.process.poll() is None


def test_curve_admits_authorised_clients_only(emulator, tmp_path, curve_admits_only):
    keys = tmp_path / "keys"
    allowed = tmp_path / "allowed"
    r = subprocess.run([sys.executable, "-m", "gaitcast", "keys", str(keys), "daemon", "client", "stranger"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    allowed.mkdir()
    (allowed / "client.key").write_bytes((keys / "client.key").read_bytes())
    config = tmp_path / "ped07.toml"
    config.write_text(f'subject = "ped07"\n[curve]\nserver_secret_key = "{keys / "daemon.key_secret"}"\nauthorized_clients = "{allowed}"\n')
    emu = emulator()
    from gaitcast.children import Child

    daemon = Child("run", ["--config", str(config), "--serial-url", emu.url, "--bind", "tcp://127.0.0.1:*", "--control", "tcp://127.0.0.1:*"])
    try:
        endpoint, control = daemon.address, daemon.next_address("control")
        server = str(keys / "daemon.key")
        curve_admits_only(endpoint, server, keys)
        assert request(control, {"command": "status"}, server_key=server, client_key=str(keys / "client.key_secret"))["ok"]
        try:
            request(control, {"command": "status"}, timeout=1.5)
            raise AssertionError("a plain client got a control reply")
        except UnavailableError:
            pass
    finally:
        daemon.stop()


def test_the_model_file_overwritten_in_place_while_running(stack, tmp_path):
    """An operator copies a new model over the one in use (cp truncates and writes
    in place): the daemon holds its own copy and keeps publishing; a reload of the
    now broken file is refused and the old model stays."""
    import shutil

    from gaitcast.models.motion.samples import resolve_model

    model = tmp_path / "model.gcm"
    shutil.copy(resolve_model("default"), model)
    s = stack(daemon_args=("--model", str(model)))
    with Subscriber(s.endpoint) as sub:
        next_pose(sub)
        with open(model, "r+b") as f:  # in place, as cp does
            f.truncate(1000)
            f.write(b"\x00" * 1000)
        frames = [next_pose(sub) for _ in range(60)]
        assert sub.counters.missed == 0 and [f.seq for f in frames] == list(range(frames[0].seq, frames[0].seq + 60))
        reply = request(s.control, {"command": "reload-model"}, timeout=30)
        assert not reply["ok"] and "reload-model" in reply["error"]
        assert len([next_pose(sub) for _ in range(15)]) == 15
    assert s.daemon.process.poll() is None
