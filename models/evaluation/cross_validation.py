"""Cross-subject and cross-corpus evaluation: how good a model is on people it never saw.

``gaitcast evaluate --cross-validate subjects --folds N`` splits the takes by the
person in them (CMU subject numbers: the folder a take is in), deals the people
into N folds of about equal size, and for each fold trains a model on the other
folds' people and scores it on this fold's (:func:`gaitcast.models.evaluation.scoring.evaluate`,
baselines included: their database is that model's training takes, their window
and K chosen on its validation takes, which belong to the training people). The
Bandai dataset-2 actors are not labelled, so its folds go by style
(``--cross-validate styles``); ``--cross-validate corpora`` trains on every
corpus but one and scores on that one (cross-corpus, both directions).

Every take is prepared once for training and at most twice for scoring (as a
scored take and as a baseline database take), however many folds there are.
"""

from __future__ import annotations

import os
from dataclasses import replace

from gaitcast.errors import ConfigError, DataError
from gaitcast.models.evaluation.scoring import BASELINES, EvalConfig, evaluate, label_of, merge
from gaitcast.models.learning.training import TrainConfig, fit, order_paths, prepare_takes
from gaitcast.models.motion.corpora import SUBJECT_PATTERN, behaviour_of, corpus_of, subject_of
from gaitcast.models.progress import progress

GROUPINGS = {
    "subjects": SUBJECT_PATTERN,
    "styles": r"dataset-2_[a-z-]+_([a-z]+)_\d+\.bvh$",
    "corpora": None,
}
"""How takes are grouped into people (or sessions): a pattern whose first group,
searched in the path, names the group; ``corpora`` groups by corpus."""


def group_of(path: str, by: str, pattern: str | None = None, scheme: str = "") -> str | None:
    """The group (person, style or corpus) of a take, ``None`` if it has none;
    ``scheme`` (the take's rig) helps tell its corpus."""
    if by == "corpora":
        return corpus_of(path, scheme).name
    return subject_of(path, pattern or GROUPINGS[by])


def make_folds(groups: dict[str, list[str]], n: int) -> list[list[str]]:
    """Deal whole groups into ``n`` folds of about equal take counts (largest group
    first into the smallest fold; ties by name: deterministic). Returns each fold's
    group names."""
    if n < 2:
        raise ConfigError(f"{n} folds: cross-validation needs at least 2")
    if len(groups) < n:
        raise DataError(f"{len(groups)} groups ({', '.join(sorted(groups))}) cannot make {n} folds")
    folds: list[list[str]] = [[] for _ in range(n)]
    sizes = [0] * n
    for name in sorted(groups, key=lambda g: (-len(groups[g]), g)):
        i = min(range(n), key=lambda k: (sizes[k], k))
        folds[i].append(name)
        sizes[i] += len(groups[name])
    return [sorted(f) for f in folds]


def _label(path: str, pattern: str) -> str:
    return behaviour_of(path) or label_of(path, pattern)


def _novelty(overall: dict, novel: dict, known: dict, behaviour: str) -> dict:
    """The model's confidence and error on a behaviour no model was trained on
    against those on the known behaviours (same unseen people)."""
    keys = ("frames", "mpjpe_cm", "confidence")
    out = {"behaviour": behaviour, "novel": {k: novel.get("model", {}).get(k) for k in keys}, "known": {k: known.get("model", {}).get(k) for k in keys},
           "variants": {name: {"novel": novel.get(name, {}).get("confidence"), "known": known.get(name, {}).get("confidence")}
                        for name in overall if name != "model" and "confidence" in overall[name]}}
    if out["novel"]["confidence"] is not None and out["known"]["confidence"] is not None:
        out["confidence_lower_on_novel"] = out["novel"]["confidence"] < out["known"]["confidence"]
    return out


def _check_folds(only_folds: tuple[int, ...], n: int) -> None:
    wrong = [i for i in only_folds if not 1 <= i <= n]
    if wrong:
        raise ConfigError(f"--only-folds {','.join(map(str, wrong))}: the split has folds 1 to {n}")


def cross_validate(
    paths: list[str],
    by: str = "subjects",
    folds: int = 5,
    train_config: TrainConfig = TrainConfig(),
    eval_config: EvalConfig = EvalConfig(),
    pattern: str | None = None,
    show_progress: bool = False,
    only_folds: tuple[int, ...] = (),
    hold_out_behaviour: str | None = None,
) -> dict:
    """Train on some people, score on the others, for every fold; the JSON-shaped report.

    Parameters
    ----------
    paths : list of str
        Every take (any rigs, any frame rates).
    by : {"subjects", "styles", "corpora"}
    folds : int
        Ignored for ``corpora`` (one fold per corpus).
    pattern : str, optional
        Overrides the grouping's pattern (its first group names the person).
    only_folds : tuple of int, optional
        Run only these folds (numbered from 1) of the same split: a protocol too
        long for one sitting, run in parts (on several machines or days) whose
        per-fold results add up to the whole.
    hold_out_behaviour : str, optional
        A behaviour (as the report's ``by_behaviour`` names it, e.g. ``run``) no
        fold's model is trained on; the scored people's takes of it are scored as
        usual, so the report's ``held_out_behaviour`` compares the confidence (and
        the error) on a behaviour never seen with that on the known ones, on the
        same unseen people.

    Returns
    -------
    dict
        ``overall`` (the model and each baseline, merged over every fold's scored
        frames), ``by_person`` and ``by_behaviour`` (the same per group and per
        behaviour), ``folds`` (each fold's people, sizes and report summary), and
        the settings.
    """
    if by not in GROUPINGS:
        raise ConfigError(f"--cross-validate {by!r}: one of {', '.join(GROUPINGS)}")
    if by != "corpora":  # before hours of preparation, not after
        _check_folds(only_folds, folds)
    ordered = order_paths(paths)
    missing = [p for p in ordered if by != "corpora" and group_of(p, by, pattern) is None]  # a corpus always is one
    if missing:
        raise DataError(f"{len(missing)} takes have no {by[:-1]} (e.g. {missing[0]}): the pattern {pattern or GROUPINGS[by]!r} does not match their paths")
    label_pattern = eval_config.label
    label = {p: _label(p, label_pattern) for p in ordered}
    if hold_out_behaviour is not None and hold_out_behaviour not in set(label.values()):
        raise DataError(f"--hold-out-behaviour {hold_out_behaviour!r}: no take has it (the takes' behaviours: {', '.join(sorted(set(label.values())))})")
    prepared = prepare_takes(ordered, train_config, show_progress)
    group = {t.path: group_of(t.path, by, pattern, t.scheme) for t in prepared}
    members: dict[str, list[str]] = {}
    for p in ordered:
        members.setdefault(group[p], []).append(p)
    fold_groups = [[g] for g in sorted(members)] if by == "corpora" else make_folds(members, folds)
    if len(fold_groups) < 2:
        raise DataError(f"only one {by[:-1]} ({', '.join(members)}): nothing to hold out")
    _check_folds(only_folds, len(fold_groups))
    run = sorted(set(only_folds)) or list(range(1, len(fold_groups) + 1))
    roots = sorted({os.path.dirname(os.path.abspath(p)) for p in ordered})
    config = replace(eval_config, train_dirs=eval_config.train_dirs or roots)
    cache: dict = {}
    parts: dict[str, dict[str, dict]] = {m: {} for m in ("model",) + BASELINES}
    fold_reports = []
    for i in progress([i - 1 for i in run], desc="folds", unit="fold", enabled=show_progress):
        held = fold_groups[i]
        held_set = set(held)
        scored = [p for p in ordered if group[p] in held_set]
        training = [t for t in prepared if group[t.path] not in held_set and label[t.path] != hold_out_behaviour]
        model, summary = fit(training, train_config, show_progress=show_progress)
        report = evaluate(model, scored, config, model_name=f"fold {i + 1}", cache=cache, keep_parts=True)
        parts["model"].update(report["parts"])
        for name, by_path in report["variant_parts"].items():
            parts.setdefault(name, {}).update(by_path)
        for name in BASELINES:
            if name in report.get("baselines", {}):
                parts[name].update(report["baselines"][name]["parts"])
        fold_reports.append({
            "fold": i + 1, "held_out": held, "scored_takes": len(scored), "frames": report["frames"],
            "training_takes": summary["takes"], "states": summary["states"],
            "trained_on": sorted({group[t.path] for t in training}),
            "behaviours_trained_on": sorted({label[t.path] for t in training}),
            "model": report["overall"], "estimator": report["estimator"],
            "variants": {name: r["overall"] for name, r in report["variants"].items()},
            **{name: report["baselines"][name]["overall"] for name in BASELINES if name in report.get("baselines", {})},
            "baseline_choice": report.get("baseline_choice"),
        })

    def merged(key) -> dict:
        out = {}
        for method, by_path in parts.items():
            if by_path:
                chosen = [v for p, v in by_path.items() if key(p)]
                out[method] = merge(chosen) if chosen else {"frames": 0}
        return out

    held_out = {g for i in run for g in fold_groups[i - 1]}
    people = sorted(held_out, key=lambda g: (len(g), g))
    behaviours = sorted({label[p] for p in ordered if group[p] in held_out})
    overall = merged(lambda p: True)
    report = {
        "protocol": f"cross-validation by {by}",
        "folds": fold_reports,
        "overall": overall,
        "by_person": {g: merged(lambda p, g=g: group[p] == g) for g in people},
        "by_behaviour": {b: merged(lambda p, b=b: label[p] == b) for b in behaviours},
        "settings": {"by": by, "pattern": pattern or GROUPINGS[by], "folds": len(fold_groups), "folds_run": run, "noise": config.noise, "misalign_deg": config.misalign,
                     "segment_frames": train_config.segment_frames, "corpus_weights": dict(train_config.corpus_weights),
                     "sensor": train_config.sensor, "motion_cutoff_hz": train_config.motion_cutoff_hz, "anti_alias_hz": train_config.features.anti_alias_hz,
                     "hold_out_behaviour": hold_out_behaviour},
    }
    if hold_out_behaviour is not None:
        report["held_out_behaviour"] = _novelty(report["overall"], merged(lambda p: label[p] == hold_out_behaviour),
                                                merged(lambda p: label[p] != hold_out_behaviour), hold_out_behaviour)
    if "knn_blend" in overall and overall["knn_blend"].get("mpjpe_cm"):
        report["gain_over_knn_blend_pct"] = round(100 * (1 - overall["model"]["mpjpe_cm"] / overall["knn_blend"]["mpjpe_cm"]), 1)
    return report
