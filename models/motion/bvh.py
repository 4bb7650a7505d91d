"""BVH reader and writer (our own: vectorised numpy, strict, with file:line errors).

Why our own: the PyPI readers parse motion lines one float at a time in Python (slow
on a 787-take corpus) and either ignore position channels below the root or fail on
channel orders other than the common ones. This one reads any channel subset and
order per joint, end sites, CRLF or mixed line endings, and honours position channels
on every joint that has them (a position channel replaces that component of the
joint's offset).

Units: positions are converted to metres. ``units="auto"`` picks the unit (m, cm,
mm, CMU ASF units of 0.056444 m as in the 31-joint CMU conversions, inch) that makes
the leg (hip to ankle, found through the joint map) 0.5 to 1.3 m long; for a
skeleton without a known joint map it goes by the longest bone that never moves
relative to its parent (under 3: m, under 25: CMU units, under 300: cm, else mm).
"""

from __future__ import annotations

import dataclasses
import logging
import os
import re
from dataclasses import dataclass

import numpy as np

from gaitcast.errors import BVHError, JointMapError
from gaitcast.models import quat
from gaitcast.models.motion.joint_map import detect_joint_map
from gaitcast.models.motion.skeleton import POSITION_CHANNELS, ROTATION_CHANNELS, Motion, Skeleton

log = logging.getLogger(__name__)

UNIT_SCALES = {"m": 1.0, "cm": 0.01, "mm": 0.001, "inch": 0.0254, "cmu": 0.056444}
_VALID_CHANNELS = POSITION_CHANNELS + ROTATION_CHANNELS


@dataclass
class _Joint:
    name: str
    parent: int
    offset: tuple[float, float, float] | None = None
    channels: tuple[str, ...] | None = None


class _Lines:
    """The file's lines as token lists, with 1-based line numbers for errors."""

    def __init__(self, text: str, source: str) -> None:
        self.lines = text.splitlines()
        self.source = source
        self.i = 0

    def error(self, problem: str, line: int | None = None) -> BVHError:
        return BVHError(self.source, line if line is not None else self.i, problem)

    def next_tokens(self, what: str) -> list[str]:
        """Tokens of the next non-blank line (``self.i`` becomes its line number)."""
        while self.i < len(self.lines):
            tokens = self.lines[self.i].split()
            self.i += 1
            if tokens:
                return tokens
        raise BVHError(self.source, len(self.lines), f"unexpected end of file, expected {what}")

    def expect(self, keyword: str) -> list[str]:
        tokens = self.next_tokens(repr(keyword))
        if tokens[0] != keyword:
            raise self.error(f"expected {keyword!r}, found {tokens[0]!r}")
        return tokens


def _floats(lines: _Lines, tokens: list[str], count: int, what: str) -> tuple[float, ...]:
    if len(tokens) != count:
        raise lines.error(f"{what} needs {count} numbers, found {len(tokens)}")
    try:
        return tuple(float(t) for t in tokens)
    except ValueError:
        raise lines.error(f"{what} has a non-numeric value in {' '.join(tokens)!r}") from None


def _name(lines: _Lines, tokens: list[str]) -> str:
    if len(tokens) < 2:
        raise lines.error(f"{tokens[0]} without a name")
    return " ".join(tokens[1:])


def _channels(lines: _Lines, tokens: list[str]) -> tuple[str, ...]:
    try:
        n = int(tokens[1])
    except (IndexError, ValueError):
        raise lines.error("CHANNELS needs a count") from None
    names = tuple(tokens[2:])
    if len(names) != n:
        raise lines.error(f"CHANNELS says {n} channels but lists {len(names)}")
    bad = [c for c in names if c not in _VALID_CHANNELS]
    if bad:
        raise lines.error(f"unknown channel {bad[0]!r}")
    if len(set(names)) != len(names):
        raise lines.error("a channel is listed twice")
    return names


def _parse_end_site(lines: _Lines) -> tuple[float, ...]:
    lines.expect("{")
    offset = _floats(lines, lines.expect("OFFSET")[1:], 3, "OFFSET")
    lines.expect("}")
    return offset


def _parse_joint(lines: _Lines, name: str, parent: int, joints: list[_Joint], end_sites: list) -> None:
    lines.expect("{")
    index = len(joints)
    joint = _Joint(name, parent)
    joints.append(joint)
    while True:
        tokens = lines.next_tokens("'}'")
        key = tokens[0]
        if key == "OFFSET":
            if joint.offset is not None:
                raise lines.error(f"joint {name!r} has a second OFFSET")
            joint.offset = _floats(lines, tokens[1:], 3, "OFFSET")
        elif key == "CHANNELS":
            if joint.channels is not None:
                raise lines.error(f"joint {name!r} has a second CHANNELS line")
            joint.channels = _channels(lines, tokens)
        elif key == "JOINT":
            _parse_joint(lines, _name(lines, tokens), index, joints, end_sites)
        elif key == "End":
            end_sites.append((index, _parse_end_site(lines)))
        elif key == "}":
            if joint.offset is None:
                raise lines.error(f"joint {name!r} has no OFFSET")
            if joint.channels is None:
                joint.channels = ()
            return
        elif key == "ROOT":
            raise lines.error("more than one ROOT is not supported")
        else:
            raise lines.error(f"unexpected {key!r} in joint {name!r}")


def _parse_hierarchy(lines: _Lines) -> tuple[list[_Joint], list[tuple[int, tuple[float, ...]]]]:
    lines.expect("HIERARCHY")
    joints: list[_Joint] = []
    end_sites: list[tuple[int, tuple[float, ...]]] = []
    _parse_joint(lines, _name(lines, lines.expect("ROOT")), -1, joints, end_sites)
    return joints, end_sites


def _scale_for(units: str | float, skeleton: Skeleton, translations: np.ndarray, source: str) -> float:
    """Metres per file unit; ``skeleton`` and ``translations`` (F, J, 3) in file units."""
    if isinstance(units, (int, float)):
        return float(units)
    if units != "auto":
        try:
            return UNIT_SCALES[units]
        except KeyError:
            raise BVHError(source, None, f"unknown units {units!r}; use one of {sorted(UNIT_SCALES)} or 'auto'") from None
    # Best evidence: a human leg (hip to ankle) is 0.5 to 1.3 m.
    try:
        leg = detect_joint_map(skeleton).leg_length()
    except JointMapError:
        leg = 0.0
    for name in ("m", "cm", "mm", "cmu", "inch"):
        if 0.5 <= leg * UNIT_SCALES[name] <= 1.3:
            return UNIT_SCALES[name]
    # Unknown skeleton: the longest bone, i.e. the longest translation of a joint that
    # does not move relative to its parent (a moving root's offset is a stage position).
    if len(translations) == 0:
        translations = skeleton.offsets[None]
    still = np.ptp(translations, axis=0).max(axis=1) < 1e-6
    still[0] = False
    bones = translations[0, still] if still.any() else translations[0, 1:]
    longest = float(np.max(np.linalg.norm(bones, axis=1))) if bones.size else 0.0
    if longest < 3.0:
        return UNIT_SCALES["m"]
    if longest < 25.0:
        return UNIT_SCALES["cmu"]
    if longest < 300.0:
        return UNIT_SCALES["cm"]
    return UNIT_SCALES["mm"]


_NUMBER = re.compile(r"[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?$")


def _parse_motion(lines: _Lines, n_channels: int) -> tuple[np.ndarray, float, int]:
    """Returns (data (F, C) in file units, frame time in seconds, line of 'Frame Time:')."""
    lines.expect("MOTION")
    tokens = lines.next_tokens("'Frames:'")
    if tokens[0] != "Frames:" or len(tokens) != 2:
        raise lines.error("expected 'Frames: N'")
    try:
        n_frames = int(tokens[1])
    except ValueError:
        raise lines.error(f"frame count {tokens[1]!r} is not a whole number") from None
    if n_frames < 0:
        raise lines.error(f"frame count {n_frames} is negative")
    tokens = lines.next_tokens("'Frame Time:'")
    time_line = lines.i
    if tokens[:2] != ["Frame", "Time:"] or len(tokens) != 3:
        raise lines.error("expected 'Frame Time: SECONDS'")
    try:
        frame_time = float(tokens[2])
    except ValueError:
        raise lines.error(f"frame time {tokens[2]!r} is not a number") from None
    first = lines.i  # 0-based index of the first motion line
    rows = lines.lines[first:]
    if not any(r.strip() for r in rows):
        if n_frames == 0 or n_channels == 0:
            return np.zeros((n_frames, n_channels)), frame_time, time_line
    elif n_channels > 0:
        # Fast path: numpy's C parser checks every row's column count; only on
        # failure do we walk the lines in Python to say which line is wrong and how.
        try:
            data = np.loadtxt(rows, dtype=np.float64, comments=None, ndmin=2)
        except ValueError:
            data = None
        if data is not None and data.shape[1] == n_channels and np.isfinite(data).all():
            if data.shape[0] == n_frames:
                return data, frame_time, time_line
            if data.shape[0] == n_frames - 1 and n_frames > 1:
                # Some exporters (two of the CMU PFNN clips) count one frame too many
                # while every line present is complete: keep the frames, say so.
                log.warning("%s: header says %d frames, the file has %d complete frames; using %d",
                            lines.source, n_frames, n_frames - 1, n_frames - 1)
                return data, frame_time, time_line
    _diagnose_motion(lines, rows, first, n_frames, n_channels)
    raise AssertionError("unreachable: diagnosis must raise")  # pragma: no cover


def _diagnose_motion(lines: _Lines, rows: list[str], first: int, n_frames: int, n_channels: int) -> None:
    """Raise the BVHError that says what is wrong with the motion lines."""
    seen = 0
    for k, row in enumerate(rows):
        tokens = row.split()
        if not tokens:
            continue
        lineno = first + k + 1
        if seen >= n_frames:
            raise lines.error(f"more motion lines than 'Frames: {n_frames}'", lineno)
        if len(tokens) != n_channels:
            raise lines.error(f"frame {seen} has {len(tokens)} values, the hierarchy declares {n_channels} channels", lineno)
        for col, t in enumerate(tokens):
            if not _NUMBER.match(t):
                raise lines.error(f"frame {seen}, value {col + 1}: {t!r} is not a finite number", lineno)
        seen += 1
    raise lines.error(f"truncated motion: 'Frames: {n_frames}' but only {seen} frames present", first + len(rows))


def parse_bvh(
    text: str,
    *,
    source: str = "<string>",
    frame_time: float | None = None,
    units: str | float = "auto",
) -> Motion:
    """Parse BVH text into a :class:`Motion` (metres, w-first quaternions).

    Parameters
    ----------
    text : str
        The whole file.
    source : str
        Name used in error messages and kept as ``Motion.source``.
    frame_time : float, optional
        Seconds per frame, overriding the header (the CMU PFNN clips say 0.0667 but
        are 60 Hz: pass ``1/60``).
    units : {"auto", "m", "cm", "mm", "inch", "cmu"} or float
        File length unit, or metres per file unit.

    Raises
    ------
    BVHError
        Malformed file; the message names ``source``, the line and the problem.
    """
    lines = _Lines(text, source)
    joints, end_sites = _parse_hierarchy(lines)
    n_channels = sum(len(j.channels) for j in joints)
    data, header_ft, time_line = _parse_motion(lines, n_channels)
    if frame_time is None:
        frame_time = header_ft
    if not frame_time > 0:
        raise BVHError(source, time_line, f"frame time must be positive, got {frame_time}")

    offsets_file = np.array([j.offset for j in joints], dtype=np.float64)
    n_frames = data.shape[0]
    rotations = quat.identity((n_frames, len(joints)))
    translations = np.broadcast_to(offsets_file, (n_frames, len(joints), 3)).copy()
    col = 0
    for j, joint in enumerate(joints):
        rot_cols, rot_axes = [], ""
        for c in joint.channels:
            if c in POSITION_CHANNELS:
                translations[:, j, POSITION_CHANNELS.index(c)] = data[:, col]
            else:
                rot_cols.append(col)
                rot_axes += c[0]
            col += 1
        if rot_cols:
            rotations[:, j] = quat.from_euler(data[:, rot_cols], rot_axes)
    file_skeleton = Skeleton(
        names=tuple(j.name for j in joints),
        parents=np.array([j.parent for j in joints], dtype=np.int64),
        offsets=offsets_file,
        channels=tuple(j.channels for j in joints),
        end_parents=np.array([p for p, _ in end_sites], dtype=np.int64),
        end_offsets=np.array([o for _, o in end_sites], dtype=np.float64).reshape(-1, 3),
    )
    scale = _scale_for(units, file_skeleton, translations, source)
    translations *= scale
    skeleton = dataclasses.replace(file_skeleton, offsets=offsets_file * scale, end_offsets=file_skeleton.end_offsets * scale)
    return Motion(skeleton, rotations, translations, float(frame_time), source)


def read_bvh(path: str | os.PathLike, *, frame_time: float | None = None, units: str | float = "auto") -> Motion:
    """Read a BVH file; see :func:`parse_bvh` for the parameters.

    Raises
    ------
    BVHError
        The file is malformed, unreadable or not text.
    """
    source = os.fspath(path)
    try:
        with open(source, encoding="utf-8-sig", errors="strict", newline=None) as f:
            text = f.read()
    except UnicodeDecodeError as e:
        raise BVHError(source, None, f"not a text file ({e.reason} at byte {e.start})") from None
    except OSError as e:
        raise BVHError(source, None, e.strerror or str(e)) from None
    return parse_bvh(text, source=source, frame_time=frame_time, units=units)


def _fmt(values: np.ndarray, precision: int) -> list[str]:
    return [" ".join(f"{v:.{precision}f}" for v in row) for row in values]


def format_bvh(motion: Motion, *, units: str | float = "cm", precision: int = 6) -> str:
    """BVH text for ``motion``, with the skeleton's channel layout.

    Rotations are written as Euler angles in each joint's channel order; a joint whose
    BVH layout has fewer than three rotation channels (or none) gets ``Zrotation
    Xrotation Yrotation`` added so no rotation is lost. Every joint whose translation
    differs from its offset during the motion must have position channels, else
    ``ValueError``.
    """
    scale = units if isinstance(units, (int, float)) else UNIT_SCALES[units]
    sk = motion.skeleton
    channels: list[tuple[str, ...]] = []
    for j in range(sk.num_joints):
        chans = sk.channels[j]
        if sum(c in ROTATION_CHANNELS for c in chans) < 3:
            pos = tuple(c for c in chans if c in POSITION_CHANNELS)
            rot = tuple(c for c in chans if c in ROTATION_CHANNELS)
            chans = pos + rot + tuple(c for c in ("Zrotation", "Xrotation", "Yrotation") if c not in rot)
        moved = np.abs(motion.translations[:, j] - sk.offsets[j]).max(initial=0.0) > 1e-9
        if moved and not any(c in POSITION_CHANNELS for c in chans):
            raise ValueError(f"joint {sk.names[j]!r} translates but has no position channels")
        channels.append(chans)

    out = ["HIERARCHY"]
    ends_by_joint: dict[int, list[np.ndarray]] = {}
    for p, o in zip(sk.end_parents, sk.end_offsets):
        ends_by_joint.setdefault(int(p), []).append(o)

    def vec(v: np.ndarray) -> str:
        return " ".join(f"{x / scale:.{precision}f}" for x in v)

    order: list[int] = []  # joints as written: the motion columns must follow this order

    def emit(j: int, depth: int) -> None:
        order.append(j)
        pad = "\t" * depth
        kind = "ROOT" if sk.parents[j] < 0 else "JOINT"
        out.append(f"{pad}{kind} {sk.names[j]}")
        out.append(f"{pad}{{")
        out.append(f"{pad}\tOFFSET {vec(sk.offsets[j])}")
        out.append(f"{pad}\tCHANNELS {len(channels[j])} {' '.join(channels[j])}")
        for c in sk.children(j):
            emit(c, depth + 1)
        for o in ends_by_joint.get(j, []):
            out.extend([f"{pad}\tEnd Site", f"{pad}\t{{", f"{pad}\t\tOFFSET {vec(o)}", f"{pad}\t}}"])
        out.append(f"{pad}}}")

    emit(0, 0)
    columns = []
    for j in order:
        chans = channels[j]
        rot_axes = "".join(c[0] for c in chans if c in ROTATION_CHANNELS)
        euler = quat.to_euler(motion.rotations[:, j], rot_axes) if rot_axes else None
        r = 0
        for c in chans:
            if c in POSITION_CHANNELS:
                columns.append(motion.translations[:, j, POSITION_CHANNELS.index(c)] / scale)
            else:
                columns.append(euler[:, r])  # type: ignore[index]
                r += 1
    data = np.stack(columns, axis=1) if columns else np.zeros((motion.num_frames, 0))
    out += ["MOTION", f"Frames: {motion.num_frames}", f"Frame Time: {motion.frame_time:.8f}"]
    out += _fmt(data, precision)
    return "\n".join(out) + "\n"


def write_bvh(path: str | os.PathLike, motion: Motion, *, units: str | float = "cm", precision: int = 6) -> None:
    """Write ``motion`` as a BVH file (see :func:`format_bvh`)."""
    text = format_bvh(motion, units=units, precision=precision)
    with open(path, "w", encoding="utf-8", newline="\n") as f:
        f.write(text)
