"""``gaitcast view`` against a real emulator -> daemon stack.

Without a browser: the HTTP side serves the bundled page, the WebSocket bridge
sends the skeleton and then poses in order, and the drop policy and rate limit
hold. With a real headless Chromium (``/usr/bin/chromium``, driven over the Chrome
DevTools Protocol with the ``websockets`` client): the page draws poses, shows a
phase the daemon's meta names, computes the same forward kinematics as
:func:`gaitcast.models.runtime.postprocess.forward_kinematics`, shows a legend of the
sides' colours and the stream's true rate (also when the page's clock runs ahead,
as under virtual time), reconnects when the bridge restarts, and its screenshot is
not blank. With ``GAITCAST_WRITE_DOCS=1`` the screenshot is saved as
``docs/viewer.png`` for the README (the README's recipe).
"""

from __future__ import annotations

import base64
import contextlib
import io
import json
import os
import re
import signal
import socket
import subprocess
import tempfile
import time
import urllib.error
import urllib.request
from pathlib import Path

import numpy as np
import pytest
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect

from gaitcast.children import Child
from gaitcast.clients.cmd_view import Page, TokenBucket
from gaitcast.clients.subscriber import Subscriber

CHROMIUM = Path("/usr/bin/chromium")
ROOT = Path(__file__).resolve().parents[2]
BACKGROUND = (0x12, 0x16, 0x1D)
LEFT_BONE = (0x5A, 0xA9, 0xFF)
RIGHT_BONE = (0xFF, 0x9A, 0x4D)
CENTRE_BONE = (0xE6, 0xE9, 0xEF)


class Viewer(Child):
    """``gaitcast view`` as a real subprocess; ``url`` is the page it printed."""

    def __init__(self, *args: str, timeout: float = 30.0) -> None:
        super().__init__("view", list(args), timeout=timeout)
        if not self.line.startswith("viewer http://"):
            self.stop()
            raise RuntimeError(f"gaitcast view did not start (first line {self.line!r}): {self.stderr}")
        self.url = self.address
        self.port = int(self.url.rstrip("/").rsplit(":", 1)[1])
        self.ws_url = "ws://" + self.url.split("://", 1)[1] + "ws"


@pytest.fixture
def viewer(started):
    """Start viewers with ``viewer(*args)``; all are stopped after the test."""
    return started(Viewer)


def fetch(url: str, headers: dict | None = None) -> tuple[int, str, bytes]:
    """(status, content type, body) of a GET."""
    try:
        with urllib.request.urlopen(urllib.request.Request(url, headers=headers or {}), timeout=10) as r:
            return r.status, r.headers.get("Content-Type", ""), r.read()
    except urllib.error.HTTPError as e:
        return e.code, e.headers.get("Content-Type", ""), e.read()


def skeleton_of(endpoint: str, timeout: float = 30.0):
    """The skeleton the daemon announces (read independently of the viewer)."""
    with Subscriber(endpoint) as sub:
        for frame in sub.frames(timeout=timeout, count=1):
            return frame.skeleton
    raise AssertionError(f"no pose from {endpoint} within {timeout} s")


def wait_for(predicate, timeout: float, what: str, interval: float = 0.1):
    """Poll ``predicate`` until it returns a true value (returned), or fail."""
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(interval)


# --- drop policy and rate limit (no network) ------------------------------------


def test_a_slow_page_keeps_only_the_newest_pose_of_each_subject():
    page = Page(websocket=None)
    page.offer("meta", "a", "meta-a")
    for seq in range(5):
        page.offer("pose", "a", f"pose-a-{seq}")
    page.offer("pose", "b", "pose-b-0")
    assert page.pending == {("meta", "a"): "meta-a", ("pose", "a"): "pose-a-4", ("pose", "b"): "pose-b-0"}
    assert page.dropped == 4
    assert page.wake.is_set()


def test_token_bucket_allows_30_hz_with_a_burst_of_2():
    bucket = TokenBucket(30.0, 2)
    t = bucket.stamp
    assert bucket.take(t) == 0.0 and bucket.take(t) == 0.0  # the burst
    wait = bucket.take(t)
    assert wait == pytest.approx(1 / 30)
    assert bucket.take(t + wait) == 0.0
    # A steady 30 Hz stream with jitter always passes.
    for k in range(2, 300):
        jitter = 0.012 * ((-1) ** k)
        assert bucket.take(t + wait + k / 30 + jitter) == 0.0
    # 60 Hz gets about half through.
    start = t + 20.0
    passed = sum(bucket.take(start + k / 60) == 0.0 for k in range(600))
    assert 290 <= passed <= 310


# --- the HTTP side and the bridge, without a browser -----------------------------


def test_page_files_and_bridge_messages(stack, viewer):
    s = stack()
    v = viewer("--endpoint", s.endpoint, "--port", "0")
    assert v.url.startswith("http://127.0.0.1:") and v.port > 0

    status, ctype, body = fetch(v.url)
    assert status == 200 and ctype.startswith("text/html")
    assert b'id="frames"' in body and b'src="viewer.js"' in body and b"://" not in body  # nothing from elsewhere
    status, ctype, body = fetch(v.url + "viewer.js")
    assert status == 200 and ctype.startswith("text/javascript") and b"gaitcastViewer" in body
    status, ctype, _ = fetch(v.url + "viewer.css")
    assert status == 200 and ctype.startswith("text/css")
    assert fetch(v.url + "secrets.txt")[0] == 404
    assert fetch(v.url + "../cmd_view.py")[0] == 404
    # Another host name (DNS rebinding) and another origin's WebSocket are refused.
    assert fetch(v.url, headers={"Host": "attacker.example"})[0] == 421
    with pytest.raises(InvalidStatus) as refused:
        connect(v.ws_url, origin="http://attacker.example", open_timeout=10)
    assert refused.value.response.status_code == 403

    with connect(v.ws_url, origin=v.url.rstrip("/"), open_timeout=10) as ws:
        messages = []
        deadline = time.monotonic() + 30
        while sum(m["type"] == "pose" for m in messages) < 45:
            assert time.monotonic() < deadline, f"only {len(messages)} messages in 30 s"
            messages.append(json.loads(ws.recv(timeout=10)))
    assert messages[0]["type"] == "hello" and messages[0]["endpoints"] == [s.endpoint]
    kinds = [m["type"] for m in messages]
    meta = messages[kinds.index("meta")]
    assert kinds.index("meta") < kinds.index("pose")
    assert meta["subject"] == "ped01" and len(meta["joints"]) == len(meta["parents"]) == len(meta["offsets"])
    assert 0 <= meta["root"] < len(meta["joints"]) and meta["phases"]
    poses = [m for m in messages if m["type"] == "pose"]
    seqs = [p["seq"] for p in poses]
    assert all(b > a for a, b in zip(seqs, seqs[1:])), seqs
    assert seqs[-1] - seqs[0] + 1 - len(seqs) <= 3  # the 30 Hz limit drops (almost) nothing of a 30 Hz daemon
    for p in poses:
        assert p["subject"] == "ped01" and len(p["rot"]) == 4 * len(meta["joints"])
        assert p["phase_name"] in meta["phases"] and 0.0 <= p["confidence"] <= 1.0 and len(p["contacts"]) == 2
        assert len(p["root_position"]) == 3
    assert v.stop() == 0
    assert "page connected" in v.stderr and "Traceback" not in v.stderr


def test_a_page_that_stops_reading_gets_the_newest_poses_not_a_backlog(stack, viewer):
    s = stack()
    v = viewer("--endpoint", s.endpoint, "--port", "0")
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    sock.connect(("127.0.0.1", v.port))
    with connect(v.ws_url, sock=sock, max_queue=4, open_timeout=10) as ws:
        seqs: list[int] = []
        while len(seqs) < 5:
            m = json.loads(ws.recv(timeout=20))
            if m["type"] == "pose":
                seqs.append(m["seq"])
        time.sleep(4.0)  # the page stalls: ~120 poses are published meanwhile
        after = []
        while len(after) < 60:
            m = json.loads(ws.recv(timeout=10))
            if m["type"] == "pose":
                after.append(m["seq"])
    assert all(b > a for a, b in zip(after, after[1:])), after
    skipped = (after[-1] - seqs[-1]) - len(after)
    # Buffers hold about 50 poses (~1.5 s); the other ~70 of the stall are dropped.
    assert skipped > 30, f"the stalled page was sent a backlog: {after}"
    assert v.stop() == 0
    dropped = re.findall(r"(\d+) poses dropped \(slow page\)", v.stderr)
    assert dropped and int(dropped[0]) > 30, v.stderr


def test_duration_stops_it_and_no_daemon_is_no_error(viewer):
    # Nothing listens on port 1: ZeroMQ keeps trying, the page is served anyway.
    v = viewer("--endpoint", "tcp://127.0.0.1:1", "--port", "0", "--duration", "1.5")
    assert fetch(v.url)[0] == 200
    assert v.process.wait(timeout=15) == 0


# --- in a real headless Chromium --------------------------------------------------


class DevTools:
    """A minimal Chrome DevTools Protocol client over one WebSocket (flat sessions)."""

    def __init__(self, url: str) -> None:
        self._stack = contextlib.ExitStack()
        self.ws = self._stack.enter_context(connect(url, max_size=None, open_timeout=20))
        self.next_id = 0
        self.events: list[dict] = []

    def call(self, method: str, params: dict | None = None, session: str | None = None, timeout: float = 30.0) -> dict:
        self.next_id += 1
        request = {"id": self.next_id, "method": method, "params": params or {}}
        if session:
            request["sessionId"] = session
        self.ws.send(json.dumps(request))
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise AssertionError(f"DevTools {method}: no answer in {timeout} s")
            reply = json.loads(self.ws.recv(timeout=left))
            if reply.get("id") == self.next_id:
                if "error" in reply:
                    raise AssertionError(f"DevTools {method}: {reply['error']}")
                return reply.get("result", {})
            if "method" in reply:
                self.events.append(reply)

    def close(self) -> None:
        self._stack.close()


class Browser:
    """Headless Chromium with one page attached over DevTools."""

    def __init__(self, profile: Path) -> None:
        self._err = tempfile.TemporaryFile(mode="w+")
        self.process = subprocess.Popen(
            [
                str(CHROMIUM), "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                "--disable-background-networking", "--disable-component-update", "--disable-sync",
                "--disable-default-apps", "--hide-scrollbars", "--window-size=1280,800",
                f"--user-data-dir={profile}", "--remote-debugging-port=0", "about:blank",
            ],
            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=self._err, start_new_session=True,
        )
        self.devtools: DevTools | None = None
        try:
            self._attach(profile / "DevToolsActivePort")
        except BaseException:
            self.close()
            raise

    def _attach(self, active: Path) -> None:

        def ready():
            if self.process.poll() is not None:
                raise AssertionError(f"chromium exited with {self.process.returncode}: {self.stderr()}")
            lines = active.read_text().split() if active.exists() else []
            return lines if len(lines) == 2 else None

        port, path = wait_for(ready, 60, "chromium's DevToolsActivePort")
        self.devtools = DevTools(f"ws://127.0.0.1:{port}{path}")
        target = self.devtools.call("Target.createTarget", {"url": "about:blank"})["targetId"]
        self.session = self.devtools.call("Target.attachToTarget", {"targetId": target, "flatten": True})["sessionId"]
        for domain in ("Page.enable", "Runtime.enable"):
            self.call(domain)
        self.call("Emulation.setDeviceMetricsOverride", {"width": 1280, "height": 800, "deviceScaleFactor": 1, "mobile": False})

    def call(self, method: str, params: dict | None = None, timeout: float = 30.0) -> dict:
        return self.devtools.call(method, params, self.session, timeout)

    def evaluate(self, expression: str):
        result = self.call("Runtime.evaluate", {"expression": expression, "returnByValue": True})
        if "exceptionDetails" in result:
            raise AssertionError(f"{expression}: {result['exceptionDetails']}")
        return result["result"].get("value")

    def exceptions(self) -> list[str]:
        """Uncaught exceptions and console errors of the page so far."""
        out = []
        for e in self.devtools.events:
            if e["method"] == "Runtime.exceptionThrown":
                out.append(json.dumps(e["params"]["exceptionDetails"])[:500])
            elif e["method"] == "Runtime.consoleAPICalled" and e["params"]["type"] == "error":
                out.append(json.dumps(e["params"]["args"])[:500])
        return out

    def stderr(self) -> str:
        self._err.seek(0)
        return self._err.read()[-3000:]

    def close(self) -> None:
        if self.devtools is not None:
            try:
                self.devtools.close()
            except Exception:
                pass
        # Chromium's helpers (zygote, renderer) share its session: end the group.
        if self.process.poll() is None:
            os.killpg(self.process.pid, signal.SIGTERM)
            try:
                self.process.wait(timeout=10)
            except subprocess.TimeoutExpired:
                os.killpg(self.process.pid, signal.SIGKILL)
                self.process.wait()
        try:
            os.killpg(self.process.pid, signal.SIGKILL)  # any helper left behind
        except ProcessLookupError:
            pass


def python_fk(skeleton, pose: dict) -> np.ndarray:
    """World joint positions of a viewer pose message by the project's own kernel."""
    from gaitcast.models.runtime.postprocess import forward_kinematics

    n = len(skeleton.joints)
    parents = np.asarray(skeleton.parents, dtype=np.int64)
    folded = np.zeros(n, dtype=bool)
    j = parents[skeleton.root]
    while j >= 0:
        folded[j] = True
        j = parents[j]
    h = pose["heading"]
    rot_g, pos_g = np.zeros((n, 4)), np.zeros((n, 3))
    forward_kinematics(
        np.asarray(pose["rot"], dtype=np.float64).reshape(n, 4), np.asarray(skeleton.offsets, dtype=np.float64),
        parents, skeleton.root, np.array([np.cos(h / 2), 0.0, np.sin(h / 2), 0.0]), np.asarray(pose["root_position"], dtype=np.float64),
        folded, rot_g, pos_g,
    )
    return pos_g


def near(image: np.ndarray, colour: tuple[int, int, int], tolerance: int = 40) -> int:
    """Pixels within ``tolerance`` (per channel) of ``colour``."""
    return int(np.all(np.abs(image[:, :, :3].astype(int) - np.array(colour)) <= tolerance, axis=2).sum())


def test_live_skeleton_in_headless_chromium(stack, viewer, tmp_path):
    if not CHROMIUM.exists():
        pytest.skip(reason=f"{CHROMIUM} not found: apt-get install -y chromium")
    image_io = pytest.importorskip("matplotlib.image")
    s = stack()
    skeleton = skeleton_of(s.endpoint)
    joints = skeleton.joints
    v = viewer("--endpoint", s.endpoint, "--port", "0")
    browser = None
    try:
        profile = tmp_path / "chromium-profile"
        profile.mkdir()
        browser = Browser(profile)
        browser.call("Page.navigate", {"url": v.url})
        wait_for(lambda: browser.evaluate("window.gaitcastViewer && window.gaitcastViewer.connected"), 30, "the page to connect")

        # Poses are drawn, and keep being drawn.
        wait_for(lambda: browser.evaluate("window.gaitcastViewer.frames") > 30, 60, "30 poses drawn")
        first = browser.evaluate("window.gaitcastViewer.frames")
        wait_for(lambda: browser.evaluate("window.gaitcastViewer.frames") > first + 5, 10, "the frame count to advance")
        state = browser.evaluate("({frames: gaitcastViewer.frames, lastSeq: gaitcastViewer.lastSeq, shown: document.getElementById('frames').textContent})")
        assert state["lastSeq"] > 0 and int(state["shown"]) >= first

        # The overlay names the subject and a phase of the daemon's meta.
        cards = browser.evaluate(
            "Array.from(document.querySelectorAll('.subject')).map(c => ({subject: c.dataset.subject,"
            " phase: c.querySelector('.phase').textContent, text: c.innerText}))"
        )
        assert [c["subject"] for c in cards] == ["ped01"]
        assert cards[0]["phase"] in skeleton.phases, cards
        assert "confidence" in cards[0]["text"]

        # Forward kinematics in JavaScript == the project's kernel; the body is
        # upright and its legs move.
        left_foot, right_foot = joints.index("leftFoot"), joints.index("rightFoot")
        head, hips = joints.index("head"), skeleton.root
        strides = []
        deadline = time.monotonic() + 20
        while len(strides) < 20:
            assert time.monotonic() < deadline, "no new drawn poses"
            snap = browser.evaluate("gaitcastViewer.snapshot()")["ped01"]
            if strides and snap["pose"]["seq"] == strides[-1][0]:
                time.sleep(0.03)
                continue
            js = np.array(snap["positions"])
            np.testing.assert_allclose(js, python_fk(skeleton, snap["pose"]), atol=1e-6)
            feet_y = (js[left_foot, 1], js[right_foot, 1])
            assert 1.3 < js[head, 1] < 2.2 and js[head, 1] > js[hips, 1] + 0.3 and js[hips, 1] > max(feet_y) + 0.4, js[[head, hips, left_foot, right_foot]]
            assert min(feet_y) < 0.3, feet_y
            strides.append((snap["pose"]["seq"], js[left_foot] - js[right_foot]))
            time.sleep(0.05)
        apart = np.array([np.hypot(d[0], d[2]) for _, d in strides])
        assert apart.max() - apart.min() > 0.2, f"the feet do not move relative to each other: {apart}"

        # The legend says which colour is which side, in the bones' own colours.
        legend = browser.evaluate(
            "Array.from(document.querySelectorAll('#legend [data-side]')).map(e => [e.dataset.side,"
            " getComputedStyle(e).backgroundColor, e.nextSibling.textContent.trim(), e.getBoundingClientRect().width])"
        )
        rgb = lambda c: f"rgb({c[0]}, {c[1]}, {c[2]})"  # noqa: E731
        assert [row[:3] for row in legend] == [
            ["left", rgb(LEFT_BONE), "left"], ["right", rgb(RIGHT_BONE), "right"], ["centre", rgb(CENTRE_BONE), "spine, head"],
        ], legend
        assert all(row[3] > 5 for row in legend), "a legend swatch is not drawn"

        # The rate shown is the stream's: 30 Hz on the sensor's clock. It stays so
        # when the page's clock runs 10 times too fast (as a headless browser's
        # virtual time does), which a rate of poses drawn per page second would not.
        def shown_rate() -> float:
            return float(browser.evaluate("document.getElementById('rate').textContent"))

        assert 29.0 <= shown_rate() <= 31.0, shown_rate()
        browser.evaluate(
            "(() => { const raf = window.requestAnimationFrame.bind(window);"
            " window.requestAnimationFrame = cb => raf(t => cb(10 * t)); })()"
        )
        time.sleep(2.0)
        rates = []
        for _ in range(5):
            rates.append(shown_rate())
            time.sleep(0.2)
        assert all(29.0 <= r <= 31.0 for r in rates), rates

        # The picture: not blank, both sides' bones visible.
        png = base64.b64decode(browser.call("Page.captureScreenshot", {"format": "png"})["data"])
        out = ROOT / "docs" / "viewer.png" if os.environ.get("GAITCAST_WRITE_DOCS") == "1" else tmp_path / "viewer.png"
        out.write_bytes(png)
        image = np.round(image_io.imread(io.BytesIO(png), format="png") * 255).astype(np.uint8)
        assert image.shape[:2] == (800, 1280)
        assert near(image, BACKGROUND, 4) < 0.97 * image.shape[0] * image.shape[1], "the screenshot is (nearly) all background"
        assert len(np.unique(image[:, :, :3].reshape(-1, 3), axis=0)) > 50
        assert near(image, LEFT_BONE) > 100 and near(image, RIGHT_BONE) > 100, "no bones of both colours drawn"

        # The bridge restarts on the same port: the page reconnects and draws on.
        assert v.stop() == 0
        wait_for(lambda: browser.evaluate("gaitcastViewer.connected") is False, 15, "the page to notice the bridge went")
        before = browser.evaluate("gaitcastViewer.frames")
        v2 = viewer("--endpoint", s.endpoint, "--port", str(v.port))
        wait_for(lambda: browser.evaluate("gaitcastViewer.connected"), 20, "the page to reconnect")
        wait_for(lambda: browser.evaluate("gaitcastViewer.frames") > before + 10, 20, "poses after reconnecting")
        assert browser.exceptions() == []
        assert v2.stop() == 0
    finally:
        if browser is not None:
            browser.close()
        v.stop()
