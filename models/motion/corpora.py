"""Where training takes come from: corpora, their licences, and the people in them.

A model inherits its data's licence. Each file is assigned a corpus by its path
(a folder named after a known corpus) or, failing that, by its rig; a model's
licence is the most restrictive of its corpora's, and its meta lists them all
with their credit lines (``gaitcast info``).
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass


@dataclass(frozen=True)
class Corpus:
    """A motion-capture corpus.

    Attributes
    ----------
    name : str
    licence : str
        What a model trained on it may be used for.
    credit : str
        The acknowledgement its terms ask for.
    commercial : bool
        Whether a model trained on it may ship in a commercial product.
    """

    name: str
    licence: str
    credit: str
    commercial: bool


BANDAI = Corpus(
    "bandai-namco-2",
    "CC BY-NC 4.0, non-commercial use only",
    "Derived from Bandai-Namco-Research-Motiondataset-2 (c) Bandai Namco Research Inc., 2022; changed: "
    "retargeted onto the canonical body, features extracted, IMU synthesised, model trained.",
    False,
)
CMU = Corpus(
    "cmu",
    "CMU Graphics Lab Motion Capture Database terms: free for research and commercial projects, including "
    "inside commercially sold products; the motion data itself may not be resold",
    "The data used in this project was obtained from mocap.cs.cmu.edu. The database was created with funding "
    "from NSF EIA-0196217.",
    True,
)
UNKNOWN = Corpus("other", "unknown: the training data's own licence applies", "", False)

_BY_FOLDER = {"bandai-namco-2": BANDAI, "bandai-namco": BANDAI, "cmu": CMU, "cmu-locomotion": CMU}
_BY_SCHEME = {"bandai-namco": BANDAI, "cmu-daz": CMU, "cmu-31": CMU}
CORPORA = {c.name: c for c in (BANDAI, CMU, UNKNOWN)}

FRAME_TIMES = {"pfnn-60hz": 1 / 60}
"""Folders whose BVH headers state a wrong frame time, and the true one, seconds
(the CMU PFNN clips say 0.0667 s; they are 60 Hz: the data README)."""


def _folders(path: str) -> list[str]:
    """The folders a file is in, nearest first."""
    return os.path.normpath(os.path.abspath(path)).split(os.sep)[-2::-1]


def corpus_of(path: str, scheme: str = "") -> Corpus:
    """The corpus of a take: by a folder of its path named exactly as a known corpus
    (``bandai-namco-2/``, ``cmu/``, ``cmu-locomotion/``) and by its rig's joint-map
    scheme; where the two disagree, the more restrictive one (a licence is never
    guessed in the permissive direction)."""
    by_folder = next((_BY_FOLDER[f.lower()] for f in _folders(path) if f.lower() in _BY_FOLDER), None)
    by_scheme = _BY_SCHEME.get(scheme)
    found = [c for c in (by_folder, by_scheme) if c is not None]
    if not found:
        return UNKNOWN
    return next((c for c in found if not c.commercial), found[0])


def frame_time_of(path: str) -> float | None:
    """The true frame time of a take whose folder is known to state a wrong one, else None."""
    return next((FRAME_TIMES[f] for f in _folders(path) if f in FRAME_TIMES), None)


def licence_of(names: set[str]) -> dict:
    """A model's licence from the names of its corpora: the most restrictive
    wins; every corpus' licence and credit line is listed.

    Returns
    -------
    dict
        ``text`` (one line for people), ``commercial_use`` (bool) and ``corpora``
        (name, licence, credit of each).
    """
    corpora = [CORPORA.get(n, UNKNOWN) for n in sorted(names)]
    commercial = all(c.commercial for c in corpora)
    terms = "; ".join(f"{c.name}: {c.licence}" for c in corpora)
    if any(c is UNKNOWN for c in corpora):
        head = "inherited from the training data (see their licences)"
    elif commercial:
        head = "commercial use allowed"
    else:
        head = next(c.licence for c in corpora if not c.commercial)
    credits = " ".join(c.credit for c in corpora if c.credit)
    return {
        "text": f"{head}. Training data: {terms}." + (f" {credits}" if credits else ""),
        "commercial_use": commercial,
        "corpora": [{"name": c.name, "licence": c.licence, "credit": c.credit} for c in corpora],
    }


SUBJECT_PATTERN = r"(?:^|/)(\d+)/[^/]+$"
"""A CMU take's subject: the number of the folder it is in (``locomotion/07/07_01.bvh``)."""
SUBJECT_ALIASES = {"114": "111"}
"""CMU subject numbers that are the same person as another (the manifest describes
both 111 and 114 as the same pregnant woman). Other repeats the data README
mentions are not identified in the manifest."""


def subject_of(path: str, pattern: str = SUBJECT_PATTERN) -> str | None:
    """The person in a take, by the first group of ``pattern`` searched in its path
    (``/`` separators), known aliases folded (:data:`SUBJECT_ALIASES`); ``None``
    when it does not match."""
    m = re.search(pattern, path.replace(os.sep, "/"))
    return SUBJECT_ALIASES.get(m.group(1), m.group(1)) if m else None


_BEHAVIOUR_WORDS = (
    ("backwards", ("backward",)),
    ("sideways", ("sideways", "sidestep", "side step", "side-step")),
    ("stairs and steps", ("stair", "step up", "steps", "stepping")),
    ("run", ("run", "jog")),
    ("jump", ("jump", "hop", "leap")),
    ("turn", ("turn", "veer", "curve", "figure", "circle", "around", "zigzag")),
    ("uneven ground", ("uneven", "obstacle", "slope", "terrain", "balanc")),
    ("walk", ("walk", "stride", "march", "sneak", "stroll", "limp")),
)


def _manifest(folder: str) -> dict[str, str] | None:
    """``file`` -> ``description`` of the ``manifest.csv`` in ``folder``, if any."""
    path = os.path.join(folder, "manifest.csv")
    if path not in _MANIFESTS:
        table = None
        if os.path.isfile(path):
            import csv

            with open(path, newline="") as f:
                table = {os.path.normpath(row["file"]): row.get("description", "") for row in csv.DictReader(f) if "file" in row}
        _MANIFESTS[path] = table
    return _MANIFESTS[path]


_MANIFESTS: dict[str, dict | None] = {}


def behaviour_of(path: str) -> str | None:
    """A take's behaviour from the ``manifest.csv`` of its corpus (an ancestor
    folder with a ``file,description`` table, as cmu-locomotion has): its
    description sorted into one of a few classes by key words (backwards,
    sideways, stairs and steps, run, jump, turn, uneven ground, walk, other);
    ``None`` without a manifest."""
    full = os.path.abspath(path)
    folder = os.path.dirname(full)
    while True:
        table = _manifest(folder)
        if table is not None:
            description = table.get(os.path.relpath(full, folder))
            if description is None:
                return None
            text = description.lower()
            return next((name for name, words in _BEHAVIOUR_WORDS if any(w in text for w in words)), "other")
        parent = os.path.dirname(folder)
        if parent == folder:
            return None
        folder = parent
