"""The VMC encoder (protocol/vmc.py) against python-osc's parser, the handedness
conversion against rotation matrices, and the bridge's option handling."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pythonosc.osc_bundle import OscBundle

from gaitcast.clients.cmd_vmc import routes
from gaitcast.errors import ConfigError, DataError
from gaitcast.models import quat
from gaitcast.models.motion import canonical
from gaitcast.protocol.vmc import VmcEncoder, VmcSender, parse_target, to_unity_position, to_unity_rotation

OFFSETS = np.array([[0.0, 0.9, 0.0]] + [[0.01 * j, -0.1, 0.02] for j in range(1, len(canonical.JOINTS))])


def _random_unit(rng, n):
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def test_the_rotation_conversion_is_the_mirror_conjugation():
    """Unity's rotation of a mirrored vector is the mirror of gaitcast's rotation:
    R_unity = M R M with M = diag(-1, 1, 1), for any rotation."""
    rng = np.random.default_rng(3)
    q = _random_unit(rng, 50)
    v = rng.normal(size=(50, 3))
    unity = quat.rotate(to_unity_rotation(q), to_unity_position(v))
    assert unity == pytest.approx(to_unity_position(quat.rotate(q, v)), abs=1e-12)
    assert to_unity_position(np.array([0.1, 0.2, 0.3])) == pytest.approx([-0.1, 0.2, 0.3])


def test_a_bundle_parses_with_python_osc_to_the_frames_values():
    rng = np.random.default_rng(5)
    rot = _random_unit(rng, len(canonical.JOINTS))
    enc = VmcEncoder(list(canonical.JOINTS), OFFSETS, 0)
    data = bytes(enc.bundle(rot, [1.5, 0.92, -3.0], 0.7, 12.25, tracking=False))
    messages = list(OscBundle(data))
    assert [m.address for m in messages[:3]] == ["/VMC/Ext/OK", "/VMC/Ext/T", "/VMC/Ext/Root/Pos"]
    assert messages[0].params == [1, 3, 0, 0] and messages[1].params == [pytest.approx(12.25)]
    root = messages[2].params
    assert root[0] == "root" and root[1:4] == pytest.approx([-1.5, 0.0, -3.0])
    assert root[4:] == pytest.approx([0.0, -math.sin(0.35), 0.0, math.cos(0.35)], abs=1e-7)
    bones = messages[3:]
    assert [m.params[0] for m in bones] == [canonical.unity_name(j) for j in canonical.JOINTS]
    for j, m in enumerate(bones):
        w, x, y, z = rot[j]
        assert m.params[4:] == pytest.approx([x, -y, -z, w], abs=1e-7)
        expected = [0.0, 0.92, 0.0] if j == 0 else [-OFFSETS[j, 0], OFFSETS[j, 1], OFFSETS[j, 2]]
        assert m.params[1:4] == pytest.approx(expected, abs=1e-7)
    # The buffer is reused: a second frame overwrites the numbers only.
    again = bytes(enc.bundle(rot, [0.0, 0.8, 0.0], 0.0, 13.0))
    assert len(again) == len(data) and list(OscBundle(again))[3].params[2] == pytest.approx(0.8)


def test_a_stream_without_humanoid_bones_is_refused():
    with pytest.raises(DataError, match="no humanoid bones"):
        VmcEncoder(["", ""], [[0, 0, 0], [0, 1, 0]], 0)
    with pytest.raises(DataError, match="not the hips"):
        VmcEncoder(list(canonical.JOINTS), OFFSETS, 3)


def test_unity_names_are_the_canonical_bodys_table():
    from gaitcast.protocol.vmc import unity_bone

    assert [unity_bone(j) for j in canonical.JOINTS] == [canonical.unity_name(j) for j in canonical.JOINTS]


def test_targets_and_routes():
    assert parse_target("10.0.0.5:39540") == ("10.0.0.5", 39540)
    assert parse_target("studio-pc") == ("studio-pc", 39539)
    assert parse_target("[::1]:39539") == ("::1", 39539)
    for bad in (":39539", "host:0", "host:70000", "host:port"):
        with pytest.raises(ValueError):
            parse_target(bad)
    a, b = ("127.0.0.1", 1), ("127.0.0.1", 2)
    assert routes(None, [a, b]) == {None: [a, b]}
    assert routes(["ped01", "ped02"], [a, b]) == {"ped01": [a], "ped02": [b]}
    with pytest.raises(ConfigError, match="one --to each"):
        routes(["ped01", "ped02"], [a])
    with pytest.raises(ConfigError, match="VMC receiver"):
        VmcSender([("no-such-host.invalid", 39539)])


def test_a_repeated_meta_keeps_the_encoder():
    sender = VmcSender([("127.0.0.1", 9)])
    meta = {"humanoid": list(canonical.JOINTS), "offsets": OFFSETS.tolist(), "root": 0}
    try:
        assert sender.use(meta) and not sender.use(dict(meta))
        assert sender.use({**meta, "offsets": (OFFSETS * 1.1).tolist()})
        sender.send(np.tile([1.0, 0, 0, 0], (len(canonical.JOINTS), 1)), [0, 0.9, 0], 0.0)
        assert sender.sent == 1 and sender.send_errors == 0
    finally:
        sender.close()
