"""Bundled sample takes, addressed as ``sample:NAME`` wherever a BVH path is taken."""

from __future__ import annotations

import os
from importlib import resources
from pathlib import Path

from gaitcast.errors import ConfigError, DataError

PREFIX = "sample:"


def sample_names() -> list[str]:
    """Names of the bundled takes (``walk``, ...)."""
    folder = resources.files("gaitcast.models") / "bundled"
    return sorted(p.name[:-4] for p in folder.iterdir() if p.name.endswith(".bvh"))


DEFAULT_MODEL = "default"


BUNDLED_MODELS = ("default", "bandai-nc")
"""Models shipped in the package: ``default`` (CMU data: commercial use allowed) and
``bandai-nc`` (CMU and Bandai-Namco data: non-commercial)."""


def resolve_model(spec: str) -> str:
    """A model file path: as given, or a bundled one by name (:data:`BUNDLED_MODELS`)."""
    if spec not in BUNDLED_MODELS:
        return spec
    path = Path(str(resources.files("gaitcast.models") / "bundled" / f"{spec}.gcm"))
    if not path.is_file():
        raise ConfigError(f"the bundled model {spec!r} is missing from this installation (models/bundled/{spec}.gcm)")
    return str(path)


def resolve_bvh(spec: str) -> str:
    """A file path for ``spec``: a path as given, or a bundled ``sample:NAME``."""
    if not spec.startswith(PREFIX):
        return spec
    name = spec[len(PREFIX):]
    path = Path(str(resources.files("gaitcast.models") / "bundled" / f"{name}.bvh"))
    if not path.is_file():
        raise ConfigError(f"no bundled sample {name!r}; samples: {', '.join(sample_names())}")
    return str(path)


def expand_bvh(specs: list[str]) -> list[str]:
    """Take paths from command-line ``--bvh`` arguments: each a BVH file, a bundled
    ``sample:NAME``, or a folder, which stands for every ``.bvh`` file below it (a
    corpus with a folder per subject), in sorted order.

    Raises
    ------
    DataError
        A folder holds no ``.bvh`` file (exit 65, as a missing file is).
    ConfigError
        ``sample:NAME`` names no bundled sample.
    """
    out = []
    for spec in specs:
        if os.path.isdir(spec):
            found = sorted(os.path.join(root, f) for root, _, files in os.walk(spec) for f in files if f.lower().endswith(".bvh"))
            if not found:
                raise DataError(f"{spec}: a folder with no .bvh file in or below it")
            out += found
        else:
            out.append(resolve_bvh(spec))
    return out
