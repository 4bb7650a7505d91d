"""Shared fixtures.

The motion-capture folder is found through one setting, ``GAITCAST_DATA`` (default
``../shared/data`` from the project root). Tests that need it use the ``data_dir``
fixture and skip, with the reason, when it is absent.
"""

from __future__ import annotations

import gc
import json
import os
import time
import tracemalloc
from pathlib import Path

import numpy as np
import pytest

from gaitcast.children import Child
from gaitcast.models import quat
from gaitcast.models.motion.skeleton import Motion, Skeleton

ROOT = Path(__file__).resolve().parent.parent
FIXTURES = Path(__file__).resolve().parent / "fixtures"


HARDWARE_REASON = "needs a real 3-Space sensor: pytest -m hardware --serial-url=/dev/ttyACM0"


def pytest_addoption(parser):
    parser.addoption("--serial-url", default=None, help="pyserial URL of a real 3-Space sensor for the hardware tests")


def pytest_collection_modifyitems(config, items):
    if config.getoption("--serial-url"):
        return
    skip = pytest.mark.skip(reason=HARDWARE_REASON)
    for item in items:
        if "hardware" in item.keywords:
            item.add_marker(skip)


@pytest.fixture(scope="session")
def serial_url(request) -> str:
    """The real sensor's URL (hardware tests only)."""
    url = request.config.getoption("--serial-url")
    if not url:
        pytest.skip(reason=HARDWARE_REASON)
    return url


class Emulator(Child):
    """``gaitcast emulate`` as a real subprocess; ``url`` is the device it printed."""

    def __init__(self, *args: str, timeout: float = 30.0) -> None:
        super().__init__("emulate", list(args), timeout=timeout)
        self.url = self.line

    def stop(self) -> dict:
        """Terminate; return the stats it logged."""
        super().stop()
        for line in reversed(self.stderr.splitlines()):
            if "emulator stats " in line:
                return json.loads(line.split("emulator stats ", 1)[1])
        return {}


@pytest.fixture
def started():
    """``started(Kind)``: a function making ``Kind(*args, **kwargs)`` objects (child
    processes); every one made in the test is stopped after it, newest first."""
    made: list = []

    def starter(kind):
        def start(*args, **kwargs):
            child = kind(*args, **kwargs)
            made.append(child)
            return child

        return start

    yield starter
    for child in reversed(made):
        child.stop()


@pytest.fixture
def emulator(started):
    """Start emulators with ``emulator(*args)``; all are stopped after the test."""
    return started(Emulator)


class Stack:
    """Emulator -> daemon, both real processes; ``endpoint`` is where the daemon
    publishes (a free port on 127.0.0.1)."""

    def __init__(self, emulator_args: tuple = (), daemon_args: tuple = ()) -> None:
        self.emulator = Emulator(*emulator_args)
        try:
            self.daemon = Child(
                "run", ["--serial-url", self.emulator.url, "--bind", "tcp://127.0.0.1:*", "--control", "tcp://127.0.0.1:*", "--subject", "ped01", *daemon_args],
            )
        except Exception:
            self.emulator.stop()
            raise
        self.endpoint = self.daemon.address
        self.control = self.daemon.next_address("control")

    def stop(self) -> int:
        """Stop both; returns the daemon's exit code."""
        code = self.daemon.stop()
        self.emulator.stop()
        return code


@pytest.fixture
def stack(started):
    """Start ``stack(emulator_args=(...), daemon_args=(...))``; stopped after the test."""
    return started(Stack)


def _data_dir() -> Path:
    return Path(os.environ.get("GAITCAST_DATA", ROOT.parent / "shared" / "data"))


@pytest.fixture(scope="session")
def data_dir() -> Path:
    """The motion-capture folder; skips the test with the reason when it is absent."""
    path = _data_dir()
    if not (path / "bandai-namco-2" / "bvh").is_dir():
        pytest.skip(reason=f"motion-capture data not found at {path} (set GAITCAST_DATA)")
    return path


@pytest.fixture(scope="session")
def fixtures() -> Path:
    return FIXTURES


@pytest.fixture(scope="session")
def small_model(fixtures):
    """(model, summary) trained on the bundled walk and the run fixture (no validation)."""
    from gaitcast.models.learning.training import TrainConfig, train
    from gaitcast.models.motion.samples import resolve_bvh

    return train([resolve_bvh("sample:walk"), str(fixtures / "bandai_run.bvh")], TrainConfig(holdout=0.0), show_progress=False)


@pytest.fixture
def curve_admits_only():
    """``curve_admits_only(endpoint, server_key, keys)`` asserts what CURVE must do."""
    return _assert_curve_admits_only


def _assert_curve_admits_only(endpoint: str, server_key: str, keys: Path, subject: str = "ped07") -> None:
    """A subscriber with ``keys/client.key_secret`` gets poses of ``subject`` from
    the CURVE server at ``endpoint``; one with ``keys/stranger.key_secret`` and a
    plain one get nothing in 2 s."""
    from gaitcast.clients.subscriber import Subscriber

    with Subscriber(endpoint, server_key=server_key, client_key=str(keys / "client.key_secret")) as good, \
            Subscriber(endpoint, server_key=server_key, client_key=str(keys / "stranger.key_secret")) as stranger, \
            Subscriber(endpoint) as plain:
        frames = list(good.frames(timeout=15, count=30))
        assert len(frames) == 30 and frames[0].subject == subject
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline:
            for sub in (stranger, plain):
                assert sub.receive(timeout=0.05) is None, "an unauthorised client got a message"
        assert stranger.counters.messages == plain.counters.messages == 0


@pytest.fixture
def imu_source():
    """A factory of short synthetic IMU streams, ``imu_source(n=400, rate=200.0)``:
    slow sinusoids around 1 g, a steady turn about +Y (the emulators' unit tests)."""
    import numpy as np

    from gaitcast.models import quat
    from gaitcast.models.sensor.virtual_imu import GRAVITY, ImuStream

    def make(n: int = 400, rate: float = 200.0) -> ImuStream:
        t = np.arange(n) / rate
        accel = np.stack((0.1 * np.sin(t), GRAVITY + 0 * t, 0.3 + 0 * t), axis=1)
        gyro = np.stack((np.cos(t), 0.2 + 0 * t, -0.1 + 0 * t), axis=1)
        q = quat.from_axis_angle(np.array([0.0, 1.0, 0.0]), 0.3 * t)
        return ImuStream(t, accel, gyro, q, rate)

    return make


@pytest.fixture(scope="session")
def project_root() -> Path:
    return ROOT


# A small skeleton with Bandai joint names, standing at rest facing +Z, Y up, metres:
# legs straight down, toes forward, arms down. Left is +X.
_JOINTS = [
    ("Hips", -1, (0.0, 0.9, 0.0)),
    ("Spine", 0, (0.0, 0.1, 0.0)),
    ("Head", 1, (0.0, 0.5, 0.0)),
    ("UpperArm_L", 1, (0.2, 0.4, 0.0)),
    ("LowerArm_L", 3, (0.0, -0.3, 0.0)),
    ("Hand_L", 4, (0.0, -0.25, 0.0)),
    ("UpperArm_R", 1, (-0.2, 0.4, 0.0)),
    ("LowerArm_R", 6, (0.0, -0.3, 0.0)),
    ("Hand_R", 7, (0.0, -0.25, 0.0)),
    ("UpperLeg_L", 0, (0.1, 0.0, 0.0)),
    ("LowerLeg_L", 9, (0.0, -0.42, 0.0)),
    ("Foot_L", 10, (0.0, -0.4, 0.0)),
    ("Toes_L", 11, (0.0, -0.06, 0.12)),
    ("UpperLeg_R", 0, (-0.1, 0.0, 0.0)),
    ("LowerLeg_R", 13, (0.0, -0.42, 0.0)),
    ("Foot_R", 14, (0.0, -0.4, 0.0)),
    ("Toes_R", 15, (0.0, -0.06, 0.12)),
]


def make_skeleton() -> Skeleton:
    channels = tuple(
        ("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation") if p < 0 else ("Zrotation", "Xrotation", "Yrotation")
        for _, p, _ in _JOINTS
    )
    return Skeleton(
        names=tuple(j[0] for j in _JOINTS),
        parents=np.array([j[1] for j in _JOINTS]),
        offsets=np.array([j[2] for j in _JOINTS], dtype=float),
        channels=channels,
        end_parents=np.array([2, 5, 8, 12, 16]),
        end_offsets=np.array([[0, 0.1, 0], [0, -0.08, 0], [0, -0.08, 0], [0, 0, 0.05], [0, 0, 0.05]], dtype=float),
    )


def make_motion(
    frames: int = 120,
    rate: float = 30.0,
    hips_position=None,
    hips_rotation=None,
) -> Motion:
    """The rest pose over ``frames`` frames; optional per-frame hips position (F, 3)
    and global hips rotation (F, 4)."""
    sk = make_skeleton()
    rot = quat.identity((frames, sk.num_joints))
    trans = np.broadcast_to(sk.offsets, (frames, sk.num_joints, 3)).copy()
    if hips_position is not None:
        trans[:, 0] = hips_position
    if hips_rotation is not None:
        rot[:, 0] = hips_rotation
    return Motion(sk, rot, trans, 1.0 / rate, "<synthetic>")


@pytest.fixture
def rest_motion() -> Motion:
    return make_motion()


@pytest.fixture
def motion_factory():
    """``make_motion(frames, rate, hips_position, hips_rotation)``."""
    return make_motion


# --- Node.js packages of the tests that run a JS program -------------------------


def _npm_install(folder: Path, target: Path, load_check: str, npm: str, node: str) -> None:
    """``npm ci`` of ``folder``'s lock file into ``target`` (built aside, then renamed)."""
    import shutil
    import subprocess
    import tempfile

    build = Path(tempfile.mkdtemp(dir=target.parent, prefix=f"{target.name}.building."))
    try:
        for name in ("package.json", "package-lock.json"):
            shutil.copy2(folder / name, build / name)
        # No install scripts and no optional (native) packages: nothing but the
        # registry's tarballs is fetched, nothing is compiled.
        r = subprocess.run([npm, "ci", "--no-audit", "--no-fund", "--omit=optional", "--ignore-scripts"],
                           cwd=build, capture_output=True, text=True, timeout=600)
        if r.returncode != 0:
            pytest.fail(f"npm ci in a copy of {folder} failed ({r.returncode}):\n{r.stdout[-2000:]}\n{r.stderr[-4000:]}")
        if subprocess.run([node, "-e", load_check], cwd=build, capture_output=True, timeout=60).returncode != 0:
            pytest.fail(f"npm ci of {folder} succeeded but its packages do not load (no prebuilt addon for this platform?):\n{r.stderr[-4000:]}")
        if target.exists():
            shutil.rmtree(target)
        os.rename(build, target)
    finally:
        if build.exists():
            shutil.rmtree(build, ignore_errors=True)


@pytest.fixture(scope="session")
def npm_modules():
    """``npm_modules(folder, load_check) -> node_modules``: ``folder``'s npm packages
    installed with ``npm ci`` from its lock file, once per lock-file hash, node
    version and platform, into ``~/.cache/gaitcast/npm/<key>/`` (``$XDG_CACHE_HOME``
    if set), and reused while ``load_check`` (a ``node -e`` script) still runs there."""
    import fcntl
    import hashlib
    import platform
    import shutil
    import subprocess

    node, npm = shutil.which("node"), shutil.which("npm")

    def install(folder: Path, load_check: str) -> Path:
        if node is None or npm is None:
            pytest.fail(f"needs node and npm on PATH (node: {node or 'not found'}, npm: {npm or 'not found'})")
        version = subprocess.run([node, "--version"], capture_output=True, text=True, timeout=30, check=True).stdout.strip()
        digest = hashlib.sha256()
        for name in ("package.json", "package-lock.json"):
            digest.update((folder / name).read_bytes())
        digest.update(f"{version} {platform.system()} {platform.machine()}".encode())
        root = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "gaitcast" / "npm"
        root.mkdir(parents=True, exist_ok=True)
        target = root / digest.hexdigest()[:16]
        with open(root / f"{target.name}.lock", "w") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)  # one install at a time per key (parallel runs)
            loads = (target / "node_modules").is_dir() and subprocess.run(
                [node, "-e", load_check], cwd=target, capture_output=True, timeout=60).returncode == 0
            if not loads:
                _npm_install(folder, target, load_check, npm, node)
        return target / "node_modules"

    return install


@pytest.fixture
def step_allocation_peak():
    """A function: the peak bytes allocated while ``rec`` (a Reconstructor) steps
    through frames 10-109 of ``y`` (F, D), above what was live before, after a
    warm-up and 10 steps.

    No garbage collection from the warm-up to the end of the measurement: a full
    collection empties CPython's free lists, and the small objects a step then
    makes come from malloc and count (a collection triggered by earlier tests'
    garbage made the HMM's allocation test flaky in CI: 4.5 kB once). Cycles the
    steps themselves make stay and count, so this is, if anything, stricter."""

    def measure(rec, y: np.ndarray) -> int:
        gc.disable()
        try:
            rec.warm_up()
            for t in range(10):
                rec.step(y[t], 0.01 * t)
            tracemalloc.start()
            base, _ = tracemalloc.get_traced_memory()
            tracemalloc.reset_peak()
            for t in range(10, 110):
                rec.step(y[t], 0.01 * t)
            _, peak = tracemalloc.get_traced_memory()
        finally:
            tracemalloc.stop()
            gc.enable()
        return peak - base

    return measure
