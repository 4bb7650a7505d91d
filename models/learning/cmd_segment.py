"""``gaitcast segment``: gait cycles and phases of BVH takes, and how many cycles
yield every phase in order.

    gaitcast segment --bvh take.bvh --plot take.png
    gaitcast segment --bvh ../shared/data/bandai-namco-2/bvh/*_walk_*.bvh --json
    gaitcast segment --bvh ../shared/data/cmu-locomotion --floor-window 0

Per behaviour it reports cycles, ``complete`` (all phases found in order, at least
one 30 Hz frame each) and ``strict`` (in order with no two events in one frame);
overall, the share of the 30 Hz frames that fall in a segment.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

from gaitcast.argtypes import floor_window, positive_float
from gaitcast.errors import ConfigError
from gaitcast.models.learning.contacts import ContactThresholds
from gaitcast.models.learning.segmentation import SegmentationConfig, segment_motion
from gaitcast.models.motion.retarget import load_take
from gaitcast.models.motion.samples import expand_bvh
from gaitcast.models.progress import progress


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="gaitcast segment", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--bvh", nargs="+", required=True, help="BVH takes or folders (every .bvh below them), or sample:walk")
    p.add_argument("--frame-time", type=positive_float, help="seconds per BVH frame, overriding the header")
    p.add_argument("--plot", help="draw contacts, crossings and phases of the (single) take to this PNG")
    p.add_argument("--floor-window", type=floor_window, default=ContactThresholds.floor_window, metavar="S",
                   help="seconds around each frame in which a foot point's floor level is taken (default %(default)s; 0: the whole take, as models before 2026-12-20)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    paths = expand_bvh(args.bvh)
    if args.plot and len(paths) != 1:
        raise ConfigError("--plot draws one take: give a single --bvh")
    config = SegmentationConfig(contacts=ContactThresholds(floor_window=args.floor_window))
    totals: dict[str, dict[str, int]] = {}
    per_file = []
    for path in progress(paths, desc="segmenting", unit="take", enabled=not args.json and len(paths) > 1):
        motion = load_take(path, frame_time=args.frame_time).motion
        seg = segment_motion(motion, config=config)
        stats = seg.completeness()
        for behaviour, d in stats.items():
            t = totals.setdefault(behaviour, {"cycles": 0, "complete": 0, "strict": 0})
            for k in t:
                t[k] += d[k]
        behaviours, _ = seg.phase_per_frame()
        per_file.append({"file": motion.source, "segments": len(seg.segments), "frames": len(behaviours),
                         "segmented_frames": sum(b is not None for b in behaviours), "by_behaviour": stats})
        if args.plot:
            from gaitcast.models.plots import plot_segmentation

            plot_segmentation(args.plot, seg, f"gait segmentation, {os.path.basename(motion.source)}")
    for t in totals.values():
        t["complete_share"] = round(t["complete"] / t["cycles"], 4) if t["cycles"] else 0.0
        t["strict_share"] = round(t["strict"] / t["cycles"], 4) if t["cycles"] else 0.0
    frames = sum(f["frames"] for f in per_file)
    segmented = round(sum(f["segmented_frames"] for f in per_file) / frames, 4) if frames else 0.0
    if args.json:
        json.dump({"takes": len(per_file), "frames": frames, "segmented_share": segmented, "by_behaviour": totals, "files": per_file}, sys.stdout)
        sys.stdout.write("\n")
        return 0
    if len(per_file) == 1:
        print(f"{per_file[0]['file']}: {per_file[0]['segments']} segments")
    print(f"{'behaviour':<12}{'cycles':>8}{'complete':>10}{'share':>8}{'strict':>8}{'share':>8}")
    for behaviour, t in sorted(totals.items()):
        print(f"{behaviour:<12}{t['cycles']:>8}{t['complete']:>10}{t['complete_share']:>8.1%}{t['strict']:>8}{t['strict_share']:>8.1%}")
    print(f"{segmented:.1%} of {frames} frames (30 Hz) in a segment")
    if args.plot:
        print(f"wrote {args.plot}")
    return 0
