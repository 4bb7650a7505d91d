"""``gaitcast info``: what a model file is: its body, licence, training data and choices.

    gaitcast info --model default
    gaitcast info --model my.gcm --json

Reads the file's description only, so it also describes model files this version
no longer runs (those trained before the canonical body), and lists their takes
for a rebuild.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter

from gaitcast.models.learning.model_file import load_model
from gaitcast.models.motion import canonical
from gaitcast.models.motion.samples import resolve_model
from gaitcast.models.runtime.network import estimators_of


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="gaitcast info", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--model", default="default", help="model file, or a bundled model's name (default, bandai-nc)")
    p.add_argument("--files", action="store_true", help="also list every training and validation file")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    return p


def describe(path: str) -> dict:
    """The description of a model file (JSON-shaped)."""
    mf = load_model(path)
    meta = mf.meta
    names = list(meta.get("skeleton", {}).get("names", []))
    provenance = meta.get("provenance", {})
    files = provenance.get("train_files", []) + provenance.get("validation_files", [])
    summary = meta.get("summary", {})
    return {
        "model": path,
        "sha256": mf.sha256,
        "size_mb": round(sum(a.nbytes for a in mf.arrays.values()) / 2**20, 2),
        "body": "canonical (VRM 1.0 humanoid bones)" if tuple(names) == canonical.JOINTS else f"a {len(names)}-joint source rig (before the canonical body: rebuild to use it)",
        "joints": names,
        "licence": meta.get("licence", ""),
        "commercial_use": meta.get("licence_terms", {}).get("commercial_use"),
        "credits": [c["credit"] for c in meta.get("licence_terms", {}).get("corpora", []) if c.get("credit")],
        "corpora": dict(Counter(f.get("corpus", "unknown") for f in files)),
        "training_takes": len(provenance.get("train_files", [])),
        "validation_takes": len(provenance.get("validation_files", [])),
        "states": summary.get("states", len(mf.arrays["state_segment"]) if "state_segment" in mf.arrays else None),
        "phases": summary.get("phases"),
        "k_segments": meta.get("k_segments"),
        "estimators": estimators_of(mf.arrays),
        "learned_estimator": meta.get("learned_estimator"),
        "command": provenance.get("command", ""),
        "gaitcast_version": provenance.get("gaitcast_version", ""),
        "files": files,
    }


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    info = describe(resolve_model(args.model))
    if not args.files:
        files = info.pop("files")
        info["files"] = len(files)
    if args.json:
        json.dump(info, sys.stdout)
        sys.stdout.write("\n")
        return 0
    print(f"{info['model']} ({info['sha256'][:12]}..., {info['size_mb']} MB of arrays)")
    print(f"body: {info['body']}, {len(info['joints'])} joints")
    print(f"licence: {info['licence']}")
    for credit in info["credits"]:
        print(f"credit: {credit}")
    print(f"trained on {info['training_takes']} takes (+{info['validation_takes']} for validation): " + ", ".join(f"{c} {n}" for c, n in info["corpora"].items()))
    print(f"{info['states']} states, {info['phases']} phases, K {info['k_segments']}; gaitcast {info['gaitcast_version']}")
    net = info["learned_estimator"]
    if net:
        c = net["config"]
        print(f"learned estimator: GRU 2 x {c['hidden']}, head {c['head']}; {c['steps']} steps on {net['frames']} frames (the default estimator)")
    else:
        print("estimator: the HMM only (no learned estimator: gaitcast train --learned)")
    if info["command"]:
        command = info["command"] if len(info["command"]) <= 300 else info["command"][:300] + f"... ({len(info['command'].split())} words; --json has it all)"
        print(f"built by: {command}")
    if args.files:
        for f in info["files"]:
            print(f"  {f['file']}  {f.get('corpus', '')}  {f['sha256'][:12]}")
    return 0
