"""Gait-phase segmentation (method.md section 4, Table 1), from poses alone.

Events are detected at 120 Hz (the motion upsampled: at 30 Hz several gait events
share a frame), segments are reported in 30 Hz frames. Per sample: heel and toe
contact of each foot (:mod:`gaitcast.models.learning.contacts`) and the crossing states
LCE / RCE (the left / right ankle is ahead of the other along the heading). Cycles
run from one right heel strike to the next and are classified by what the feet do:

- **walking** (some double support, no flight): the eight phases of Table 1, right
  leg as reference. Each phase starts with the event that Table 1's start condition
  adds to the previous one: IC-LR at the right heel strike (``RH & LT``), LR-MST at
  left toe-off (``!LT``), MST-TST at LCE, TST-PSW at right heel-off (``!RH``),
  PSW-ISW at left heel strike (``LH``), ISW-MSW at right toe-off (``!RT``), MSW-TSW
  at RCE, TSW-IC when the right tibia passes vertical (the ankle ahead of the knee:
  the Rancho Los Amigos definition of terminal swing). Table 1's TSW condition
  ``!RH & !RT & LT`` holds through the whole right swing, and reading it as left
  heel-off fails on a fifth of the Bandai cycles, whose left heel stays down until
  the right strike. Each event is the first sample, at or
  after the previous phase's start, where its state holds, so the phases are in
  Table 1's order by construction; a cycle is complete when all eight fit before
  the next strike with at least one 30 Hz frame each. How often the events also
  occur strictly in that order without such a tie is reported too (``strict``):
  in the Bandai walks the crossings often come after the heel-offs they should
  precede, so the literal table holds for about half the cycles.
- **running** (flight, no double support): Table 1's double-support conditions
  never hold, so running has its own six phases, found the same way: right
  strike, LCE, right toe-off (flight), left strike, RCE, left toe-off (flight).
- **turning**: a walking cycle whose heading changes by more than
  ``turn_deg`` is labelled ``turn-left`` / ``turn-right`` (same eight phases).
- **standing**: both feet flat and the hips nearly still for at least
  ``stand_min_s``: ``stand`` segments of about one second each.
- **jumps and hops** (spans of a second or more that no cycle or standing covers,
  as in the CMU clips): split by
  contact state and hip-height extremes, as Eom et al. do: each support span
  next to a flight becomes ``down`` (hips descending to their lowest) and ``up``,
  each span with no contact ``flight``; behaviour ``jump`` when two feet take off
  or land, ``hop`` when the same foot does both. A flight from one foot to the
  other is a running stride no cycle covered (a start or a stop), not a hop.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from gaitcast.models.learning.contacts import ContactThresholds, foot_contacts
from gaitcast.models.motion.joint_map import JointMap, detect_joint_map
from gaitcast.models.motion.skeleton import Motion
from gaitcast.models.sensor.features import FRAME_RATE, body_heading

WALK_PHASES = ("IC-LR", "LR-MST", "MST-TST", "TST-PSW", "PSW-ISW", "ISW-MSW", "MSW-TSW", "TSW-IC")
RUN_PHASES = ("R-stance-1", "R-stance-2", "flight-1", "L-stance-1", "L-stance-2", "flight-2")
STAND_PHASES = ("stand",)
JUMP_PHASES = ("down", "up", "flight")
EVENT_RATE = 120.0
"""Hz: gait events are found at this rate, segments reported at 30 Hz."""
PHASES = {"walk": WALK_PHASES, "turn-left": WALK_PHASES, "turn-right": WALK_PHASES, "run": RUN_PHASES,
          "stand": STAND_PHASES, "jump": JUMP_PHASES, "hop": JUMP_PHASES}


@dataclass(frozen=True)
class SegmentationConfig:
    """Parameters of the segmentation (recorded in a model file)."""

    contacts: ContactThresholds = ContactThresholds()
    turn_deg: float = 15.0
    stand_min_s: float = 0.5
    stand_speed: float = 0.1  # leg lengths per second
    stand_chunk_s: float = 1.0
    jump_min_s: float = 1.0  # shortest span, not explained by cycles, searched for jumps


@dataclass(frozen=True)
class Segment:
    """Frames ``start:stop`` (30 Hz) of one phase of one behaviour."""

    behaviour: str
    phase: int
    start: int
    stop: int

    @property
    def phase_name(self) -> str:
        return PHASES[self.behaviour][self.phase]

    def __len__(self) -> int:
        return self.stop - self.start


@dataclass(frozen=True)
class Cycle:
    """One right-strike-to-right-strike cycle (30 Hz frames): ``complete`` when every
    phase was found in order, ``strict`` when no two events had to share a frame."""

    behaviour: str
    start: int
    stop: int
    complete: bool
    strict: bool = False


@dataclass
class Segmentation:
    """What :func:`segment_motion` found.

    Attributes
    ----------
    contacts : dict of str to ndarray of bool, shape (F,)
        ``right_heel``, ``right_toe``, ``left_heel``, ``left_toe``.
    lce, rce : ndarray of bool, shape (F,)
        Left (right) ankle ahead of the other along the heading.
    cycles : list of Cycle
    segments : list of Segment
        Phase segments of complete cycles, standing and jump/hop spans, in time order.
    times : ndarray, shape (F,)
    heading : ndarray, shape (F,)
        Facing direction, radians.
    """

    contacts: dict[str, np.ndarray]
    lce: np.ndarray
    rce: np.ndarray
    cycles: list[Cycle]
    segments: list[Segment]
    times: np.ndarray
    heading: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0))

    def feet_down(self, n: int) -> np.ndarray:
        """Whether each foot (left, right) touches the ground (heel or toe) in the
        first ``n`` frames, as 0.0 / 1.0, shape (n, 2); frames past the end are 0."""
        out = np.zeros((n, 2))
        m = min(n, len(self.contacts["left_heel"]))
        out[:m, 0] = self.contacts["left_heel"][:m] | self.contacts["left_toe"][:m]
        out[:m, 1] = self.contacts["right_heel"][:m] | self.contacts["right_toe"][:m]
        return out

    def phase_per_frame(self) -> tuple[list[str | None], np.ndarray]:
        """Behaviour (None outside segments) and phase index (-1) of every frame."""
        behaviour: list[str | None] = [None] * len(self.times)
        phase = np.full(len(self.times), -1)
        for s in self.segments:
            behaviour[s.start : s.stop] = [s.behaviour] * len(s)
            phase[s.start : s.stop] = s.phase
        return behaviour, phase

    def completeness(self) -> dict[str, dict[str, int]]:
        """Per behaviour: cycles, complete cycles, strictly ordered cycles."""
        out: dict[str, dict[str, int]] = {}
        for c in self.cycles:
            d = out.setdefault(c.behaviour, {"cycles": 0, "complete": 0, "strict": 0})
            d["cycles"] += 1
            d["complete"] += int(c.complete)
            d["strict"] += int(c.strict)
        return out


def _rising(mask: np.ndarray) -> np.ndarray:
    """Samples where ``mask`` turns true (not the first sample: a strike needs a before)."""
    return np.flatnonzero(mask & ~np.concatenate(([True], mask[:-1])))


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(start, stop) of every run of true values, a run at the start included."""
    edges = np.diff(np.concatenate(([0], mask.astype(np.int8), [0])))
    return list(zip(np.flatnonzero(edges == 1).tolist(), np.flatnonzero(edges == -1).tolist()))


def _debounce(mask: np.ndarray, shortest: int) -> np.ndarray:
    """``mask`` without runs (of either value) shorter than ``shortest`` samples:
    a contact that flickers for a sample at a threshold is not an event."""
    out = mask.copy()
    for value in (False, True):
        for a, b in _runs(out == value):
            if b - a < shortest and a > 0 and b < len(out):
                out[a:b] = not value
    return out


def _sequence(events: list[np.ndarray], start: int, stop: int, step: int) -> tuple[list[int] | None, bool]:
    """Phase starts (120 Hz samples) for one cycle: each event the first sample at or
    after the previous start where its state holds. Returns (starts or None when they
    do not fit with ``step`` samples each, strict: no event needed a tie)."""
    starts, strict = [start], True
    for state in events:
        idx = np.flatnonzero(state[starts[-1] : stop])
        if len(idx) == 0:
            return None, False
        at = starts[-1] + int(idx[0])
        if at < starts[-1] + step:
            strict = strict and at > starts[-1]
            at = starts[-1] + step  # a tie (within one 30 Hz frame): one frame each
        starts.append(at)
    fits = starts[-1] + step <= stop
    return (starts if fits else None), strict and fits


def _jump_segments(c: dict[str, np.ndarray], height: np.ndarray, start: int, stop: int) -> list[Segment]:
    """Contact-plus-speed segmentation of frames no cycle explains.

    A flight is a jump when two feet take off or land, a hop when the same foot
    takes off and lands; a flight from one foot to the other is a running stride
    (a start or a stop no cycle covered), not a jump. The support around an
    accepted flight splits at the hips' lowest point into ``down`` and ``up``.
    """
    right = c["right_heel"] | c["right_toe"]
    left = c["left_heel"] | c["left_toe"]
    # 0 flight, 1 left only, 2 right only, 3 both
    state = (left.astype(int) + 2 * right.astype(int))[start:stop]
    if not (state == 0).any():
        return []  # no flight: not a jump or a hop
    edges = np.flatnonzero(np.diff(state)) + 1
    bounds = np.concatenate(([0], edges, [len(state)]))
    groups = [(int(a), int(b), int(state[a])) for a, b in zip(bounds[:-1], bounds[1:])]
    behaviour_of_flight: dict[int, str] = {}
    for i, (_, _, st) in enumerate(groups):
        if st != 0 or i == 0 or i + 1 == len(groups):
            continue  # a flight must have a take-off and a landing in the span
        before, after = groups[i - 1][2], groups[i + 1][2]
        if before == 3 or after == 3:
            behaviour_of_flight[i] = "jump"
        elif before == after:
            behaviour_of_flight[i] = "hop"
    out: list[Segment] = []
    for i, (a, b, st) in enumerate(groups):
        if st == 0:
            if i in behaviour_of_flight:
                out.append(Segment(behaviour_of_flight[i], JUMP_PHASES.index("flight"), start + a, start + b))
            continue
        near = [behaviour_of_flight[j] for j in (i - 1, i + 1) if j in behaviour_of_flight]
        if not near:
            continue  # support that neither lands from nor takes off into a jump or hop
        behaviour = near[-1]
        low = a + int(np.argmin(height[start + a : start + b]))
        if low > a:
            out.append(Segment(behaviour, JUMP_PHASES.index("down"), start + a, start + low))
        if b > low:
            out.append(Segment(behaviour, JUMP_PHASES.index("up"), start + low, start + b))
    return out


def segment_motion(motion: Motion, joint_map: JointMap | None = None, config: SegmentationConfig = SegmentationConfig()) -> Segmentation:
    """Segment ``motion`` into gait cycles and phase segments (30 Hz frames)."""
    jm = joint_map or detect_joint_map(motion.skeleton, motion.source)
    fine = motion.resample(EVENT_RATE)
    per = int(EVENT_RATE // FRAME_RATE)  # event samples per 30 Hz frame
    c = {k: _debounce(v, per) for k, v in foot_contacts(fine, jm, config.contacts).contacts.items()}
    rot_g, pos_g = fine.forward_kinematics()
    heading = body_heading(jm, pos_g)
    forward = np.stack((np.sin(heading), np.zeros_like(heading), np.cos(heading)), axis=1)
    ahead = np.sum((jm.positions(rot_g, pos_g, "left_foot") - jm.positions(rot_g, pos_g, "right_foot")) * forward, axis=1)
    lce, rce = ahead > 0, ahead < 0
    shin = jm.positions(rot_g, pos_g, "right_lower_leg") - jm.positions(rot_g, pos_g, "right_foot")
    # The right tibia at (or within ~6 degrees of) vertical: some slow, bent-knee gaits
    # never quite bring the ankle ahead of the knee before the heel strikes.
    tibia_forward = np.sum(shin * forward, axis=1) < 0.1 * np.linalg.norm(shin, axis=1)
    RH, RT, LH, LT = c["right_heel"], c["right_toe"], c["left_heel"], c["left_toe"]
    R, L = RH | RT, LH | LT
    motion30 = motion.resample(FRAME_RATE)
    n30 = min(motion30.num_frames, len(RH[::per]))

    def frame(sample: int) -> int:
        # Half up, not to even: events one frame apart must land in different frames.
        return min(n30, (int(sample) + per // 2) // per)

    segments: list[Segment] = []
    cycles: list[Cycle] = []
    covered = np.zeros(n30, dtype=bool)
    walk_events = [~LT, lce, ~RH, LH, ~RT, rce, tibia_forward]
    run_events = [lce, ~R, L, rce, ~L]
    strikes = _rising(RH)
    both, none = R & L, ~(R | L)
    for s, e in zip(strikes[:-1], strikes[1:]):
        if e - s > 3 * EVENT_RATE:
            continue  # a pause, not a cycle
        double, flight = both[s:e].any(), none[s:e].any()
        if double and not flight:
            starts, strict = _sequence(walk_events, int(s), int(e), per)
            turn = np.degrees(heading[e] - heading[s])
            behaviour = "walk" if abs(turn) <= config.turn_deg else ("turn-left" if turn > 0 else "turn-right")
        elif flight and not double:
            starts, strict = _sequence(run_events, int(s), int(e), per)
            behaviour = "run"
        else:
            continue  # neither pattern (a hop, a stumble): left to the jump segmentation
        cycles.append(Cycle(behaviour, frame(s), frame(e), starts is not None, strict))
        covered[frame(s) : frame(e)] = True  # a walk or run cycle, complete or not: never a jump
        if starts is None:
            continue
        bounds = [frame(x) for x in starts] + [frame(e)]
        segments += [Segment(behaviour, p, a, b) for p, (a, b) in enumerate(zip(bounds[:-1], bounds[1:]))]

    # The rest at 30 Hz (every fourth event sample): standing, then jumps and hops.
    n = n30
    sub = slice(0, None, per)
    c30 = {k: v[sub][:n] for k, v in c.items()}
    hips = pos_g[sub][:n, jm.joint("hips")]
    leg = jm.leg_length()
    speed = np.linalg.norm(np.gradient(hips[:, [0, 2]], 1.0 / FRAME_RATE, axis=0), axis=1) if n > 1 else np.zeros(n)
    flat = c30["right_heel"] & c30["right_toe"] & c30["left_heel"] & c30["left_toe"] & (speed < config.stand_speed * leg) & ~covered
    chunk = max(1, int(round(config.stand_chunk_s * FRAME_RATE)))
    for a, b in _runs(flat):
        if b - a >= config.stand_min_s * FRAME_RATE:
            pieces = max(1, (b - a) // chunk)
            cuts = np.linspace(a, b, pieces + 1).round().astype(int)
            segments += [Segment("stand", 0, int(x), int(y)) for x, y in zip(cuts[:-1], cuts[1:])]
            covered[a:b] = True
    for a, b in _runs(~covered):
        if b - a >= config.jump_min_s * FRAME_RATE:  # not the half stride before a first cycle
            segments += _jump_segments(c30, hips[:, 1], a, b)

    segments.sort(key=lambda seg: seg.start)
    return Segmentation(c30, lce[sub][:n], rce[sub][:n], cycles, segments, motion30.times[:n], heading[sub][:n]
    )
