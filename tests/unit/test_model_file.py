import numpy as np
import pytest

from gaitcast.errors import ModelError
from gaitcast.models.learning.model_file import FORMAT_VERSION, load_model, save_model

REQUIRED = {"means": ("<f4", 2), "parents": ("<i8", 1)}


@pytest.fixture
def model(tmp_path):
    rng = np.random.default_rng(0)
    arrays = {
        "means": rng.normal(size=(50, 9)).astype(np.float32),
        "parents": np.arange(-1, 21, dtype=np.int64),
        "flags": np.array([True, False, True]),
    }
    path = tmp_path / "m.gcm"
    digest = save_model(path, arrays, {"format": "test", "licence": "CC BY-NC 4.0"})
    return path, arrays, digest


def test_round_trip_identical_arrays_and_hash(model):
    path, arrays, digest = model
    for use_mmap in (True, False):
        m = load_model(path, required=REQUIRED, use_mmap=use_mmap)
        assert m.sha256 == digest and m.meta["licence"] == "CC BY-NC 4.0"
        assert set(m.arrays) == set(arrays)
        for name, a in arrays.items():
            np.testing.assert_array_equal(m.arrays[name], a)
            assert m.arrays[name].dtype == a.dtype
        assert m.arrays["means"].ctypes.data % 64 == 0 or not use_mmap  # aligned in the file


def test_same_content_same_hash(tmp_path, model):
    path, arrays, digest = model
    assert save_model(tmp_path / "again.gcm", arrays, {"format": "test", "licence": "CC BY-NC 4.0"}) == digest


def _expect(path, message, **kw):
    with pytest.raises(ModelError) as info:
        load_model(path, **kw)
    assert str(path) in str(info.value) and message in str(info.value)
    return str(info.value)


def test_truncated(model):
    path, _, _ = model
    data = path.read_bytes()
    for cut in (10, 200, len(data) - 100):
        path.write_bytes(data[:cut])
        _expect(path, "truncated")


def test_flipped_byte_anywhere(model):
    path, _, _ = model
    data = bytearray(path.read_bytes())
    for position in range(0, len(data), 7):  # prefix, header, its padding, arrays, their padding
        bad = bytearray(data)
        bad[position] ^= 0x01
        path.write_bytes(bytes(bad))
        with pytest.raises(ModelError):
            load_model(path)
    bad = bytearray(data)
    bad[len(data) - 200] ^= 0x01  # inside the arrays
    path.write_bytes(bytes(bad))
    _expect(path, "content hash mismatch: the file is corrupt")


def test_wrong_version_and_magic(model):
    path, _, _ = model
    data = bytearray(path.read_bytes())
    data[16:20] = (FORMAT_VERSION + 1).to_bytes(4, "little")
    path.write_bytes(bytes(data))
    _expect(path, f"model format version {FORMAT_VERSION + 1}; this gaitcast reads version {FORMAT_VERSION}")
    data[0:4] = b"NOPE"
    path.write_bytes(bytes(data))
    _expect(path, "not a gaitcast model file")


def test_missing_or_mistyped_array(model, tmp_path):
    path, arrays, _ = model
    _expect(path, "missing array 'transitions'", required={"transitions": ("<f4", 2)})
    _expect(path, "array 'means' is <f4 with 2 dimensions, expected <f8 with 2", required={"means": ("<f8", 2)})


def test_missing_file_and_not_a_model(tmp_path):
    _expect(tmp_path / "none.gcm", "cannot read model file")
    junk = tmp_path / "junk.gcm"
    junk.write_bytes(b"x" * 100)
    _expect(junk, "not a gaitcast model file")


def test_hostile_headers_are_model_errors_not_tracebacks(model):
    path, _, _ = model
    data = path.read_bytes()
    head_len = int.from_bytes(data[24:32], "little")
    header = data[32 : 32 + head_len]
    for old, new in ((b'"licence":"CC BY-NC 4.0"', b'"licence":NaN'), (b'"shape":[50,9]', b'"shape":[9e99,9]'),
                     (b'"shape":[50,9]', b'"shape":[4294967296,4294967296]')):
        assert old in header, old
        patched = header.replace(old, new).ljust(head_len)
        path.write_bytes(data[:32] + patched[:head_len] + data[32 + head_len :])
        with pytest.raises(ModelError):
            load_model(path)
    nested = (b"[" * 100_000 + b"]" * 100_000)[:head_len]
    path.write_bytes(data[:32] + nested.ljust(head_len) + data[32 + head_len :])
    _expect(path, "malformed header")
