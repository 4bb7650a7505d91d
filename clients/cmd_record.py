"""``gaitcast record``: write a daemon's live pose stream to a BVH file.

    gaitcast record -o take.bvh [--endpoint tcp://127.0.0.1:5555 ...] [--subject ped07]
                    [--duration S] [--frames N] [--timeout S] [--origin] [--force] [--json]
    gaitcast record --recover take.bvh.partial [-o take.bvh]

Stops at Ctrl-C or SIGTERM, after ``--duration`` seconds of motion (``S x rate``
frames) or after ``--frames`` frames. The file is a BVH in centimetres, the
topmost joint with position and ``Zrotation Xrotation Yrotation`` channels, the
others rotations only, at the daemon's rate (``Frame Time`` 1/30 s); it imports
in Blender (scale 0.01 for metres) and MotionBuilder. The ROOT's OFFSET is zero and
its position channels are the hips' world position, so readers that add the
OFFSET to the channels and readers that let the channels replace it agree. The
take is where the daemon's root is (which wanders with the walk: tens of metres);
``--origin`` starts it at the origin facing +Z. Without ``--subject`` the
first subject seen on the endpoints is recorded (and named).

Nothing received is lost. While recording, every frame goes to ``<out>.partial``
as it arrives: a BVH header whose ``Frames:`` count has fixed width and is
rewritten after each frame, then one motion line per frame; the file is fsynced
once a second. On stop the final ``<out>`` is written atomically (``<out>.tmp``
with the exact count, then renamed) and the ``.partial`` removed. If the
recorder dies (SIGKILL, power loss) the ``.partial`` stays: it is already a BVH
(at worst one frame not yet counted, or a torn last line after a power cut);
``gaitcast record --recover <out>.partial`` keeps every complete frame and writes
``<out>``.

Frames lost in transit (a gap in ``seq``) are filled by repeating the last pose,
so the file's timing stays true; they are counted in the summary. A restarted
daemon (new session) or a changed skeleton ends the recording (the file holds
what came before; skeletons are never mixed), as does a stream silent for
``--timeout`` seconds. Exit status: 0 when stopped as asked (signal, duration,
frames), 1 when the stream ended it, 69 when no frame arrived, 78 for a bad
option or an output path that cannot be written.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import shutil
import signal
import time
from typing import Any

from gaitcast.argtypes import positive_float, positive_int, subject_id
from gaitcast.errors import ConfigError, DataError, GaitcastError
from gaitcast.files import fsync_directory

log = logging.getLogger(__name__)

DEFAULT_ENDPOINT = "tcp://127.0.0.1:5555"
SYNC_INTERVAL_S = 1.0
MAX_GAP_S = 60.0
"""A seq jump longer than this is not filled: it ends the recording."""


class NoFramesError(GaitcastError, TimeoutError):
    """No pose frame arrived from the endpoints in time (exit 69, EX_UNAVAILABLE)."""

    exit_code = 69


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="gaitcast record", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("-o", "--output", help="BVH file to write")
    p.add_argument("--endpoint", action="append", help=f"daemon or broker endpoint; repeat for several (default {DEFAULT_ENDPOINT})")
    p.add_argument("--subject", type=subject_id, help="subject to record (default: the first one seen)")
    p.add_argument("--duration", type=positive_float, metavar="S", help="stop after S seconds of motion")
    p.add_argument("--frames", type=positive_int, metavar="N", help="stop after N frames")
    p.add_argument("--timeout", type=positive_float, default=10.0, metavar="S",
                   help="give up when no frame arrives for S seconds, first frame included (default 10)")
    p.add_argument("--force", action="store_true", help="overwrite an existing output (and a left-over .partial)")
    p.add_argument("--origin", action="store_true",
                   help="start the take at the origin facing +Z (the first frame's hips over (0, 0), heading 0; the whole take moved and turned with it)")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    p.add_argument("--recover", metavar="PARTIAL", help="turn a .partial left by a recorder that died into the BVH (-o, default: PARTIAL without .partial)")
    return p


# --- the crash-safe file ---


class PartialFile:
    """``<out>.partial``: BVH header with a patchable count, then motion lines.

    Each :meth:`append` writes its lines with one ``write`` and then rewrites the
    count in place, so the file on disk is a BVH after every frame; :meth:`sync`
    (once a second) makes it durable. :meth:`finish` writes the final file.
    """

    def __init__(self, path: str, force: bool) -> None:
        from gaitcast.clients.bvh_writer import FRAMES_WIDTH

        self.path = path
        self.frames = 0
        self._width = FRAMES_WIDTH
        self._header = ""
        self._count_at = 0
        self._motion_at = 0
        self._end = 0
        flags = os.O_WRONLY | os.O_CREAT | (os.O_TRUNC if force else os.O_EXCL)
        try:
            self.fd = os.open(path, flags, 0o644)
        except FileExistsError:
            raise ConfigError(f"{path} exists (left by a recorder that died?): recover it with "
                              f"'gaitcast record --recover {path}', or pass --force to discard it") from None
        except OSError as e:
            raise ConfigError(f"cannot write {path}: {e.strerror or e}") from None

    def start(self, hierarchy: str, frame_time: float) -> None:
        from gaitcast.clients.bvh_writer import motion_header

        self._hierarchy, self._frame_time = hierarchy, frame_time
        head = hierarchy.encode() + motion_header(0, frame_time, self._width).encode()
        self._count_at = len(hierarchy.encode()) + len(b"MOTION\nFrames: ")
        self._motion_at, self._end = len(head), 0
        self._write(head)

    def _write(self, data: bytes) -> None:
        view = memoryview(data)
        while view:
            n = os.pwrite(self.fd, view, self._end)
            self._end += n
            view = view[n:]

    def append(self, lines: list[str]) -> None:
        self._write("".join(line + "\n" for line in lines).encode())
        self.frames += len(lines)
        os.pwrite(self.fd, f"{self.frames:<{self._width}d}".encode(), self._count_at)

    def sync(self) -> None:
        os.fsync(self.fd)

    def close(self) -> None:
        if self.fd >= 0:
            os.close(self.fd)
            self.fd = -1

    def discard(self) -> None:
        self.close()
        try:
            os.unlink(self.path)
        except OSError:
            pass

    def finish(self, out: str) -> None:
        """Write ``out`` atomically (``out.tmp``, exact count, renamed); remove the partial."""
        from gaitcast.clients.bvh_writer import motion_header

        self.sync()
        self.close()
        tmp = out + ".tmp"
        try:
            with open(self.path, "rb") as src, open(tmp, "wb") as dst:
                dst.write(self._hierarchy.encode() + motion_header(self.frames, self._frame_time).encode())
                src.seek(self._motion_at)
                shutil.copyfileobj(src, dst, 1 << 20)
                dst.flush()
                os.fsync(dst.fileno())
            os.replace(tmp, out)
        except OSError as e:
            raise ConfigError(f"cannot write {out}: {e.strerror or e}; every frame is in {self.path} "
                              f"('gaitcast record --recover {self.path}')") from None
        fsync_directory(os.path.dirname(os.path.abspath(out)))
        os.unlink(self.path)


def recover(partial: str, out: str, force: bool = False) -> dict[str, Any]:
    """Write the BVH ``out`` from ``partial`` with every complete frame in it.

    Raises
    ------
    DataError
        ``partial`` is not a recorder's BVH.
    ConfigError
        It cannot be read, or ``out`` exists (without ``force``) or cannot be written.
    """
    if os.path.exists(out) and not force:
        raise ConfigError(f"{out} exists: pass --force to overwrite it, or -o another path")
    try:
        with open(partial, encoding="utf-8") as f:
            text = f.read()
    except UnicodeDecodeError:
        raise DataError(f"{partial}: not a text file") from None
    except OSError as e:
        raise ConfigError(f"cannot read {partial}: {e.strerror or e}") from None
    lines = text.split("\n")
    try:
        motion = next(i for i, line in enumerate(lines) if line.strip() == "MOTION")
    except StopIteration:
        raise DataError(f"{partial}: no MOTION section (not a BVH, or cut in its header)") from None
    if len(lines) < motion + 3 or not lines[motion + 2].startswith("Frame Time:"):
        raise DataError(f"{partial}: cut in its MOTION header")
    try:
        frame_time = lines[motion + 2].split()[2]
        float(frame_time)
    except (IndexError, ValueError):
        raise DataError(f"{partial}:{motion + 3}: bad Frame Time line {lines[motion + 2]!r}") from None
    n_channels = 0
    for number, line in enumerate(lines[:motion], 1):
        tokens = line.split()
        if tokens and tokens[0] == "CHANNELS":
            try:
                n_channels += int(tokens[1])
            except (IndexError, ValueError):
                raise DataError(f"{partial}:{number}: bad CHANNELS line {line.strip()!r}") from None
    good: list[str] = []
    for line in lines[motion + 3:]:
        tokens = line.split()
        if len(tokens) != n_channels:
            break  # a torn last line, or the end
        try:
            [float(t) for t in tokens]
        except ValueError:
            break
        good.append(line.rstrip())
    body = "\n".join(lines[:motion]) + f"\nMOTION\nFrames: {len(good)}\nFrame Time: {frame_time}\n"
    tmp = out + ".tmp"
    try:
        with open(tmp, "w", encoding="utf-8", newline="\n") as f:
            f.write(body + "".join(line + "\n" for line in good))
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, out)
    except OSError as e:
        raise ConfigError(f"cannot write {out}: {e.strerror or e}") from None
    dropped = sum(1 for line in lines[motion + 3 + len(good):] if line.strip())
    return {"path": out, "recovered_from": partial, "frames": len(good), "torn_lines_dropped": dropped,
            "frame_time": float(frame_time), "duration_s": round(len(good) * float(frame_time), 3)}


# --- recording ---


def _skeleton_key(sk) -> tuple:
    return (tuple(sk.joints), tuple(sk.parents), tuple(tuple(round(v, 9) for v in o) for o in sk.offsets), sk.root,
            float(sk.meta.get("rate_hz", 30.0)))


def _check_output(out: str, force: bool) -> None:
    if os.path.isdir(out):
        raise ConfigError(f"{out} is a directory: -o names the BVH file to write")
    folder = os.path.dirname(os.path.abspath(out))
    if not os.path.isdir(folder):
        raise ConfigError(f"cannot write {out}: folder {folder} does not exist")
    if os.path.exists(out) and not force:
        raise ConfigError(f"{out} exists: pass --force to overwrite it, or -o another path")
    if not os.access(folder, os.W_OK):
        raise ConfigError(f"cannot write {out}: folder {folder} is not writable")


class Recorder:
    """The recording loop's state (one subject, one session, one skeleton)."""

    def __init__(self, args: argparse.Namespace, partial: PartialFile) -> None:
        self.args = args
        self.partial = partial
        self.subject: str | None = args.subject
        self.session = ""
        self.key: tuple | None = None
        self.layout = None
        self.skeleton = None
        self.frame_time = 1.0 / 30.0
        self.limit: int | None = None
        self.last_line: str | None = None
        self.received = 0
        self.gaps = 0
        self.filled = 0
        self.ignored: set[str] = set()
        self.stop_reason = ""
        self.stop_asked = ""
        self.started_wall = 0.0
        self.origin: tuple[float, float, float] | None = None
        """``--origin``: the first frame's root x, z (metres) and heading (radians)."""

    def first(self, frame) -> None:
        from gaitcast.clients.bvh_writer import BvhLayout

        sk = frame.skeleton
        self.subject, self.session, self.key = frame.subject, frame.session, _skeleton_key(sk)
        self.skeleton = sk  # the subscriber hands out this object until a new meta arrives
        self.layout = BvhLayout(sk.joints, sk.parents, sk.offsets, sk.root)
        rate = float(sk.meta.get("rate_hz", 30.0)) or 30.0
        self.frame_time = 1.0 / rate
        limits = []
        if self.args.frames:
            limits.append(self.args.frames)
        if self.args.duration:
            limits.append(max(1, round(self.args.duration * rate)))
        self.limit = min(limits) if limits else None
        self.partial.start(self.layout.hierarchy(), self.frame_time)
        self.started_wall = time.monotonic()
        how = "" if self.args.subject else " (the first subject seen; choose with --subject)"
        log.info("recording gaitcast/%s/ session %s%s: %d joints at %g Hz to %s (in progress: %s)",
                 frame.subject, frame.session, how, len(sk.joints), rate, self.args.output, self.partial.path)

    def add(self, frame) -> bool:
        """Record ``frame``; False when the recording must end (reason in ``stop_reason``)."""
        if self.subject is not None and frame.subject != self.subject:
            if frame.subject not in self.ignored:
                self.ignored.add(frame.subject)
                log.info("ignoring subject %s (recording %s)", frame.subject, self.subject)
            return True
        if self.layout is None:
            self.first(frame)
        elif frame.session != self.session:
            self.stop_reason = f"the daemon restarted (session {self.session} -> {frame.session}); recording stopped, not mixing sessions"
            return False
        elif frame.skeleton is not self.skeleton:  # a new meta: compare what it says
            if _skeleton_key(frame.skeleton) != self.key:
                self.stop_reason = "the daemon's skeleton changed; recording stopped, not mixing skeletons"
                return False
            self.skeleton = frame.skeleton
        lines: list[str] = []
        if frame.missed and self.last_line is not None:
            if frame.missed * self.frame_time > MAX_GAP_S:
                self.stop_reason = f"seq jumped by {frame.missed} frames ({frame.missed * self.frame_time:.0f} s); recording stopped"
                return False
            fill = frame.missed if self.limit is None else min(frame.missed, self.limit - self.partial.frames)
            lines += [self.last_line] * fill
            self.gaps += 1
            self.filled += fill
            log.warning("%d frame(s) lost before seq %d: repeated the last pose", frame.missed, frame.seq)
        f = frame.fields
        if self.limit is None or self.partial.frames + len(lines) < self.limit:
            position, heading = self._placed(f["root_position"], f["heading"])
            line = self.layout.motion_lines(frame.rotations, position, heading)[0]
            lines.append(line)
            self.last_line = line
            self.received += 1
        if lines:
            self.partial.append(lines)
        if self.limit is not None and self.partial.frames >= self.limit:
            self.stop_asked = "frames" if self.args.frames and self.partial.frames >= self.args.frames else "duration"
            return False
        return True

    def _placed(self, position: list[float], heading: float) -> tuple[list[float], float]:
        """The root's position (metres) and heading (radians) as written: as
        streamed, or with ``--origin`` relative to the first frame's place and
        heading (height kept)."""
        if not self.args.origin:
            return position, heading
        if self.origin is None:
            self.origin = (position[0], position[2], heading)
        x0, z0, h0 = self.origin
        s, c = math.sin(-h0), math.cos(-h0)
        dx, dz = position[0] - x0, position[2] - z0
        return [c * dx + s * dz, position[1], -s * dx + c * dz], heading - h0

    def summary(self) -> dict[str, Any]:
        frames = self.partial.frames
        return {
            "path": self.args.output,
            "subject": self.subject,
            "session": self.session,
            "frames": frames,
            "received": self.received,
            "gaps": self.gaps,
            "gaps_filled": self.filled,
            "duration_s": round(frames * self.frame_time, 3),
            "frame_time": self.frame_time,
            "joints": len(self.layout.joints) if self.layout else 0,
            "wall_s": round(time.monotonic() - self.started_wall, 3) if self.started_wall else 0.0,
            "stopped": self.stop_asked or "stream",
            "reason": self.stop_reason,
            "ignored_subjects": sorted(self.ignored),
        }


def _print_summary(summary: dict[str, Any], as_json: bool) -> None:
    if as_json:
        print(json.dumps(summary), flush=True)
        return
    s = summary
    if "recovered_from" in s:
        print(f"recovered {s['frames']} frames ({s['duration_s']:.2f} s) from {s['recovered_from']} to {s['path']}"
              + (f"; dropped {s['torn_lines_dropped']} torn line(s)" if s["torn_lines_dropped"] else ""), flush=True)
        return
    gaps = f", {s['gaps_filled']} frame(s) filled in {s['gaps']} gap(s)" if s["gaps"] else ", no gaps"
    print(f"recorded {s['frames']} frames ({s['duration_s']:.2f} s) of {s['subject']}{gaps} to {s['path']}", flush=True)
    if s["reason"]:
        print(f"stopped early: {s['reason']}", flush=True)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.recover:
        if any([args.endpoint, args.subject, args.duration, args.frames]):
            raise ConfigError("--recover takes only -o, --force and --json")
        out = args.output or (args.recover[: -len(".partial")] if args.recover.endswith(".partial") else args.recover + ".bvh")
        summary = recover(args.recover, out, args.force)
        _print_summary(summary, args.json)
        return 0
    if not args.output:
        raise ConfigError("-o/--output: the BVH file to write")
    out = args.output
    _check_output(out, args.force)

    from gaitcast.clients.subscriber import PoseFrame, Subscriber

    endpoints = args.endpoint or [DEFAULT_ENDPOINT]
    partial = PartialFile(out + ".partial", args.force)
    try:
        sub = Subscriber(endpoints, subject=args.subject)
    except GaitcastError:
        partial.discard()
        raise
    rec = Recorder(args, partial)
    stop = []

    def on_signal(signum: int, _frame) -> None:
        stop.append(signal.Signals(signum).name)

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        last_frame = time.monotonic()
        next_sync = last_frame + SYNC_INTERVAL_S
        while not stop:
            msg = sub.receive(0.2)
            now = time.monotonic()
            if isinstance(msg, PoseFrame):
                last_frame = now
                if not rec.add(msg):
                    break
            elif now - last_frame > args.timeout:
                if rec.layout is None:
                    partial.discard()
                    what = f"subject {args.subject}" if args.subject else "any subject"
                    raise NoFramesError(f"no pose frames of {what} from {' '.join(endpoints)} within {args.timeout:g} s (is the daemon running?)")
                rec.stop_reason = f"no frames for {args.timeout:g} s (the daemon stopped?)"
                break
            if rec.layout is not None and now >= next_sync:
                partial.sync()
                next_sync = now + SYNC_INTERVAL_S
        if stop:
            rec.stop_asked = "signal"
        if rec.layout is None or partial.frames == 0:
            partial.discard()
            raise NoFramesError("stopped before any pose frame arrived: nothing written")
        partial.finish(out)
    except BaseException:
        if partial.frames:
            partial.close()  # keep every frame there (recoverable), just release it
            log.error("recording interrupted: its %d frames are in %s ('gaitcast record --recover %s')", partial.frames, partial.path, partial.path)
        else:
            partial.discard()
        raise
    finally:
        for s, handler in old.items():
            signal.signal(s, handler)
        sub.close()
    summary = rec.summary()
    log.info("stopped (%s) after %d frames", stop[0] if stop else summary["stopped"], summary["frames"])
    _print_summary(summary, args.json)
    return 0 if rec.stop_asked else 1


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
