"""Bundled sample takes, addressed as ``sample:NAME`` wherever a BVH path is taken."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from gaitcast.errors import ConfigError

PREFIX = "sample:"


def sample_names() -> list[str]:
    """Names of the bundled takes (``walk``, ...)."""
    folder = resources.files("gaitcast.models") / "bundled"
    return sorted(p.name[:-4] for p in folder.iterdir() if p.name.endswith(".bvh"))


DEFAULT_MODEL = "default"


def resolve_model(spec: str) -> str:
    """A model file path: as given, or the bundled one for ``default``."""
    if spec != DEFAULT_MODEL:
        return spec
    path = Path(str(resources.files("gaitcast.models") / "bundled" / "default.gcm"))
    if not path.is_file():
        raise ConfigError("the bundled default model is missing from this installation (models/bundled/default.gcm)")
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
