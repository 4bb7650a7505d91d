"""``gaitcast lsl``'s pure part: the stream declaration and its description, where a
pose's values land in a sample, the clock mapping, when an outlet is replaced; and
the command's error without pylsl. pylsl is in the test extra: no skipping here."""

import os
import subprocess
import sys
import time
import xml.etree.ElementTree as ET
from array import array

import msgpack
import numpy as np
import pylsl
import pytest

from gaitcast.cli import COMMANDS
from gaitcast.clients import lsl_outlet
from gaitcast.clients.subscriber import PoseFrame, Skeleton
from gaitcast.protocol import wire


@pytest.fixture(scope="module")
def meta(fixtures) -> dict:
    """The canonical body's meta (21 joints), as the bundled default's daemon sends it."""
    frames = msgpack.unpackb((fixtures / "wire_v1" / "meta_canonical.msgpack").read_bytes())
    return wire.decode(frames).fields


def known_frame(meta: dict) -> PoseFrame:
    """A pose whose every value is distinct: joint j's rotation is the unit
    quaternion along (j + 1, 0.1, -0.2 j, 0.01 j^2)."""
    rot = []
    for j in range(len(meta["joints"])):
        q = np.array([j + 1.0, 0.1, -0.2 * j, 0.01 * j * j])
        rot += list(q / np.linalg.norm(q))
    fields = dict(wire.FIELDS["pose"], v=1, seq=7, session=meta["session"], t_capture_ns=1_800_000_000_123_456_789,
                  t_sample_ns=1_800_000_000_103_456_789,
                  root_position=[1.25, 0.93, -3.5], heading=-2.75, phase=12, confidence=0.625, contacts=[0.875, 0.0625])
    skeleton = Skeleton.from_meta(wire.Message("ped01", "meta", meta))
    return PoseFrame("ped01", meta["session"], 7, skeleton, array("f", rot), array("f"), fields, 0)


def test_layout_labels_types_and_units_of_the_canonical_body(meta):
    chans = lsl_outlet.channels(meta["joints"], meta["root"])
    assert len(chans) == lsl_outlet.channel_count(21) == 4 * 21 + 8 == 92
    assert [c.label for c in chans[:8]] == ["hips_w", "hips_x", "hips_y", "hips_z", "leftUpperLeg_w", "leftUpperLeg_x", "leftUpperLeg_y", "leftUpperLeg_z"]
    assert [c.type for c in chans[4:8]] == ["OrientationA", "OrientationB", "OrientationC", "OrientationD"]
    assert chans[4 * 20].label == "rightHand_w" and chans[4 * 20].object == "rightHand"
    assert {c.unit for c in chans[:84]} == {"normalized"}
    tail = [(c.label, c.type, c.unit) for c in chans[84:]]
    assert tail == [
        ("root_x", "PositionX", "meters"), ("root_y", "PositionY", "meters"), ("root_z", "PositionZ", "meters"),
        ("heading", "OrientationH", "radians"), ("phase", "GaitPhase", "index"), ("confidence", "Confidence", "normalized"),
        ("contact_left", "Contact", "normalized"), ("contact_right", "Contact", "normalized"),
    ]
    assert chans[84].object == "hips" and chans[88].object == ""
    assert len({c.label for c in chans}) == 92  # no label twice


def test_stream_info_and_its_description(meta):
    info = lsl_outlet.stream_info("ped01", dict(meta, sensor_serial="1234ABCD"))
    assert (info.name(), info.type(), info.channel_count(), info.nominal_srate()) == ("gaitcast ped01", "MoCap", 92, 30.0)
    assert info.channel_format() == pylsl.cf_float32 and info.source_id() == "1234ABCD"
    assert info.get_channel_labels() == [c.label for c in lsl_outlet.channels(meta["joints"])]
    assert info.get_channel_units()[84:87] == ["meters"] * 3
    desc = ET.fromstring(info.as_xml()).find("desc")
    joints = desc.findall("skeleton/joint")
    assert [j.findtext("name") for j in joints] == meta["joints"] == [j.findtext("humanoid") for j in joints]
    assert [int(j.findtext("parent")) for j in joints] == meta["parents"]
    for j, row in zip(joints, meta["offsets"]):
        assert [float(j.findtext(f"offset/{a}")) for a in "XYZ"] == row  # repr: exact
    assert desc.findtext("skeleton/root") == "0"
    assert [p.text for p in desc.findall("phases/phase")] == meta["phases"]
    assert desc.findtext("axes/up") == "+Y" and desc.findtext("axes/forward") == "+Z" and desc.findtext("rotation/order") == "wxyz"
    g = desc.find("gaitcast")
    assert g.findtext("session") == meta["session"] and g.findtext("model_hash") == meta["model_hash"]
    assert g.findtext("licence") == meta["licence"] and g.findtext("licence").startswith("commercial use allowed")
    assert desc.findtext("acquisition/serial_number") == "1234ABCD"
    # No serial yet (no sensor connected): the subject names the source.
    assert lsl_outlet.stream_info("ped01", meta).source_id() == "gaitcast-ped01"


def test_pose_sample_puts_each_value_in_its_column(meta):
    frame = known_frame(meta)
    out = lsl_outlet.new_sample(21)
    assert out.dtype == np.float32 and out.shape == (92,)
    assert lsl_outlet.pose_sample(frame, out) is out
    labels = [c.label for c in lsl_outlet.channels(meta["joints"])]
    for j, name in enumerate(meta["joints"]):
        w, x, y, z = frame.rotation(j)
        column = labels.index(f"{name}_w")
        np.testing.assert_array_equal(out[column:column + 4], np.float32([w, x, y, z]))
    assert out[labels.index("leftFoot_w")] == np.float32(frame.rotation(3)[0])  # joint 3 is leftFoot
    np.testing.assert_array_equal(out[84:], np.float32([1.25, 0.93, -3.5, -2.75, 12, 0.625, 0.875, 0.0625]))
    # No phase: -1, and the buffer is overwritten in place on the next frame.
    frame.fields["phase"] = -1
    lsl_outlet.pose_sample(frame, out)
    assert out[labels.index("phase")] == -1.0
    with pytest.raises(ValueError, match="21 joints"):
        lsl_outlet.pose_sample(frame, np.zeros(91, dtype=np.float32))


def test_pose_sample_allocates_nothing_that_stays(meta):
    import tracemalloc

    frame, out = known_frame(meta), lsl_outlet.new_sample(21)
    lsl_outlet.pose_sample(frame, out)
    tracemalloc.start()
    before = tracemalloc.get_traced_memory()[0]
    for _ in range(3000):
        lsl_outlet.pose_sample(frame, out)
    grown = tracemalloc.get_traced_memory()[0] - before
    tracemalloc.stop()
    assert grown < 1024, grown


def test_clock_mapping_is_one_offset():
    # Fake clocks: LSL reads 100.000 and 100.002 s around a wall reading.
    readings = iter([100.000, 100.002] * 9)
    clock = lsl_outlet.LslClock.measure(local_clock=lambda: next(readings), wall_ns=lambda: 1_800_000_000_000_000_000)
    assert clock.offset_ns == 100_001_000_000 - 1_800_000_000_000_000_000
    assert clock(1_800_000_000_000_000_000) == pytest.approx(100.001, abs=1e-9)
    assert clock(1_800_000_000_500_000_000) - clock(1_800_000_000_000_000_000) == pytest.approx(0.5, abs=1e-9)
    # A microsecond stays a microsecond (Unix time in float seconds would quantise it to ~0.24 us).
    assert clock(1_800_000_000_000_001_000) - clock(1_800_000_000_000_000_000) == pytest.approx(1e-6, abs=1e-9)
    # The tightest pair wins: a pre-empted pair (2 ms wide) loses to a 2 us one.
    readings = iter([5.0, 5.002, 7.0, 7.000002, 9.0, 9.01])
    walls = iter([1_000_000_000, 3_000_000_000, 5_000_000_000])
    clock = lsl_outlet.LslClock.measure(tries=3, local_clock=lambda: next(readings), wall_ns=lambda: next(walls))
    assert clock(3_000_000_000) == pytest.approx(7.000001, abs=1e-9)
    # The real clocks: now on the wall clock is now on LSL's, within a millisecond.
    clock = lsl_outlet.LslClock.measure()
    assert abs(clock(time.time_ns()) - pylsl.local_clock()) < 1e-3


def test_when_an_outlet_is_replaced(meta):
    known = dict(meta, sensor_serial="1234ABCD")
    key = lsl_outlet.outlet_key(known)
    assert key == (92, "1234ABCD", tuple(meta["phases"]))
    assert not lsl_outlet.needs_new_outlet(key, dict(known, session="restarted"))  # a daemon restart
    assert not lsl_outlet.needs_new_outlet(key, dict(known, model_hash="another model, same body"))
    assert not lsl_outlet.needs_new_outlet(key, dict(known, sensor_serial=""))  # restarted, sensor not connected yet
    assert lsl_outlet.needs_new_outlet(key, dict(known, sensor_serial="5678EF01"))  # another sensor
    assert lsl_outlet.needs_new_outlet(key, dict(known, joints=meta["joints"] + ["extra"]))  # another body
    assert lsl_outlet.needs_new_outlet(key, dict(known, phases=["walk/a", "walk/b"]))  # a model of other phases
    assert lsl_outlet.needs_new_outlet(lsl_outlet.outlet_key(meta), known)  # the serial becomes known: source_id changes


def test_the_bridge_makes_keeps_and_replaces_outlets(meta):
    from gaitcast.clients.cmd_lsl import Bridge

    clock = lsl_outlet.LslClock(0)
    bridge = Bridge(clock, {"ped01"})
    no_serial = wire.Message("ped01", "meta", dict(meta, sensor_serial=""))
    bridge.on_meta(no_serial)
    assert bridge.outlets == {}  # its source_id would change when the sensor connects: wait
    frame = known_frame(meta)
    bridge.on_pose(frame)  # poses without a serial: the subject names the stream
    assert bridge.outlets["ped01"].info.source_id() == "gaitcast-ped01" and bridge.created == 1
    bridge.on_meta(wire.Message("ped01", "meta", dict(meta, sensor_serial="1234ABCD")))
    first = bridge.outlets["ped01"]
    assert first.info.source_id() == "1234ABCD" and bridge.created == 2
    for restarted in (dict(meta, session="new", sensor_serial=""), dict(meta, session="new", sensor_serial="1234ABCD")):
        bridge.on_meta(wire.Message("ped01", "meta", restarted))
        assert bridge.outlets["ped01"] is first  # a daemon restart keeps the stream
    # Stamped with the frame's instant (t_sample_ns); two frames of one instant still increase.
    bridge.on_pose(frame)
    bridge.on_pose(frame)
    assert first.pushed == 2 and first.last_ts == pytest.approx(clock(frame.fields["t_sample_ns"]) + 1e-6, abs=1e-9)
    older = PoseFrame("ped01", "s", 0, frame.skeleton, frame.rotations, frame.posterior, dict(frame.fields, t_sample_ns=0), 0)
    bridge.on_pose(older)  # a daemon before t_sample_ns: its capture time (20 ms later)
    assert first.pushed == 3 and first.last_ts == pytest.approx(clock(frame.fields["t_capture_ns"]), abs=1e-9)
    bridge.on_pose(PoseFrame("ped02", "s", 0, frame.skeleton, frame.rotations, frame.posterior, frame.fields, 0))
    assert set(bridge.outlets) == {"ped01"}  # not a subject asked for
    wider = dict(meta, sensor_serial="1234ABCD", joints=meta["joints"] + ["jaw"], parents=meta["parents"] + [12],
                 offsets=meta["offsets"] + [[0.0, 0.1, 0.0]], humanoid=meta["humanoid"] + ["jaw"])
    bridge.on_meta(wire.Message("ped01", "meta", wider))
    assert bridge.outlets["ped01"].info.channel_count() == 96 and bridge.created == 3
    bridge.close()


def test_registered_among_the_client_commands():
    names = list(COMMANDS)
    assert names.index("lsl") > names.index("broker") and COMMANDS["lsl"][0] == "gaitcast.clients.cmd_lsl"


def test_without_pylsl_a_clear_error_not_a_traceback(tmp_path):
    fake = tmp_path / "pylsl"
    fake.mkdir()
    (fake / "__init__.py").write_text("raise ImportError(\"No module named 'pylsl'\")\n")
    env = dict(os.environ, PYTHONPATH=str(tmp_path))
    r = subprocess.run([sys.executable, "-P", "-m", "gaitcast", "lsl", "--duration", "1"], capture_output=True, text=True, timeout=60, env=env)
    assert r.returncode == 1, r.stderr  # a missing extra is exit 1, like --plot without matplotlib
    assert "pip install 'gaitcast[lsl]'" in r.stderr and "Traceback" not in r.stderr
