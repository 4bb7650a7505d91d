import json
import subprocess
import sys

import numpy as np

from gaitcast.models.learning import segmentation as sg
from gaitcast.models.motion.bvh import read_bvh
from gaitcast.models.motion.samples import resolve_bvh


def test_bundled_walk_yields_every_phase_in_order():
    seg = sg.segment_motion(read_bvh(resolve_bvh("sample:walk")))
    assert seg.completeness() == {"walk": {"cycles": 7, "complete": 7, "strict": 7}}
    for cycle in seg.cycles:
        inside = [s for s in seg.segments if cycle.start <= s.start < cycle.stop]
        assert [s.phase for s in inside] == list(range(8))
        assert all(len(s) >= 1 for s in inside)
        # contiguous: each phase ends where the next begins, the last at the next strike
        assert all(a.stop == b.start for a, b in zip(inside, inside[1:])) and inside[-1].stop == cycle.stop
    behaviour, phase = seg.phase_per_frame()
    assert behaviour[seg.cycles[0].start] == "walk" and phase[seg.cycles[0].start] == 0
    assert len(phase) == len(seg.times) == 273


def test_run_has_six_phases_with_flight(fixtures):
    seg = sg.segment_motion(read_bvh(fixtures / "bandai_run.bvh"))
    runs = [c for c in seg.cycles if c.behaviour == "run" and c.complete]
    assert runs, seg.cycles
    inside = [s for s in seg.segments if runs[0].start <= s.start < runs[0].stop]
    assert [s.phase_name for s in inside] == list(sg.RUN_PHASES)
    flight = inside[2]
    c = seg.contacts
    air = ~(c["right_heel"] | c["right_toe"] | c["left_heel"] | c["left_toe"])
    assert air[flight.start : flight.stop].mean() > 0.5


def test_standing_still_is_cut_into_stand_segments(rest_motion):
    seg = sg.segment_motion(rest_motion)  # 120 frames at rest
    assert {s.behaviour for s in seg.segments} == {"stand"} and not seg.cycles
    assert sum(len(s) for s in seg.segments) == 120 and all(25 <= len(s) <= 35 for s in seg.segments)


def test_a_two_foot_jump_is_down_up_flight_down(motion_factory):
    n = 90
    t = np.arange(n) / 30.0
    # Crouch, push off, 0.3 s in the air, land and absorb.
    height = 0.9 - 0.08 * np.sin(np.clip((t - 0.3) / 0.6, 0, 1) * np.pi)
    air = (t > 1.2) & (t < 1.8)
    height = np.where(air, 0.9 + 1.5 * (0.3**2 - (t - 1.5) ** 2), height)
    height = np.where(t >= 1.8, 0.9 - 0.08 * np.sin(np.clip((t - 1.8) / 0.6, 0, 1) * np.pi), height)
    hips = np.stack((np.zeros(n), height, np.zeros(n)), axis=1)
    seg = sg.segment_motion(motion_factory(n, 30.0, hips_position=hips))
    names = [(s.behaviour, s.phase_name) for s in seg.segments]
    assert ("jump", "flight") in names
    i = names.index(("jump", "flight"))
    assert names[i - 1] == ("jump", "up") and names[i + 1] == ("jump", "down")


def test_debounce_removes_flicker_but_keeps_real_runs():
    mask = np.array([1, 1, 1, 1, 0, 1, 1, 1, 1, 0, 0, 0, 0, 0, 1, 0, 0, 0, 0], dtype=bool)
    out = sg._debounce(mask, 3)
    assert out.tolist() == [1, 1, 1, 1, 1, 1, 1, 1, 1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0]


def test_sequence_breaks_ties_by_one_frame_and_reports_strictness():
    n = 40
    a = np.zeros(n, bool)
    a[10:] = True
    b = np.zeros(n, bool)
    b[10:] = True  # the same sample as a: a tie
    starts, strict = sg._sequence([a, b], 0, n, 4)
    assert starts == [0, 10, 14] and not strict
    b[:] = False
    b[20:] = True
    assert sg._sequence([a, b], 0, n, 4) == ([0, 10, 20], True)
    assert sg._sequence([a, b], 0, 22, 4) == (None, False)  # does not fit


def test_segment_command_json_and_plot(tmp_path):
    out = tmp_path / "walk.png"
    result = subprocess.run([sys.executable, "-m", "gaitcast", "segment", "--bvh", "sample:walk", "--plot", str(out), "--json"],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    summary = json.loads(result.stdout)
    assert summary["by_behaviour"]["walk"]["complete_share"] == 1.0
    assert summary["frames"] == 273 and 0.5 < summary["segmented_share"] <= 1.0
    assert summary["files"][0]["segmented_frames"] == round(summary["segmented_share"] * 273)
    assert out.read_bytes()[:4] == b"\x89PNG"
    two = subprocess.run([sys.executable, "-m", "gaitcast", "segment", "--bvh", "sample:walk", "sample:walk", "--plot", str(out)],
                         capture_output=True, text=True, timeout=120)
    assert two.returncode == 78 and "--plot draws one take" in two.stderr


def test_a_floor_that_is_not_flat_keeps_every_step():
    """The bundled walk on a floor that rises 4 cm over the take (CMU's floors drift
    2 to 4 cm within a take): with each point's level taken locally every cycle is
    still found; with one level for the whole take (models before it) steps are lost."""
    from dataclasses import replace

    from gaitcast.models.learning.contacts import ContactThresholds

    walk = read_bvh(resolve_bvh("sample:walk"))
    translations = walk.translations.copy()
    translations[:, 0, 1] += np.linspace(0.0, 0.04, walk.num_frames)
    ramped = replace(walk, translations=translations)
    local = sg.segment_motion(ramped)
    assert local.completeness() == {"walk": {"cycles": 7, "complete": 7, "strict": 7}}
    whole = sg.segment_motion(ramped, config=sg.SegmentationConfig(contacts=ContactThresholds(floor_window=0.0)))
    assert whole.completeness().get("walk", {}).get("complete", 0) < 7
