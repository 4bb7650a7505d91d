"""The architecture rules of design.md, checked on the installed package."""

import ast
import subprocess
import sys
from pathlib import Path

import gaitcast.models


def _imports(folder: Path, package: str) -> set[str]:
    """Every module a folder's files import, relative imports resolved, and
    ``from pkg import name`` counted as ``pkg.name`` too."""
    names = set()
    for path in folder.rglob("*.py"):
        if "node_modules" in path.parts:  # the JavaScript client's installed packages
            continue
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names.update(a.name for a in node.names)
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    parent = package.rsplit(".", node.level - 1)[0] if node.level > 1 else package
                    base = f"{parent}.{base}" if base else parent
                names.add(base)
                names.update(f"{base}.{a.name}" for a in node.names)
    return names


def test_models_never_imports_daemon_or_clients():
    imported = _imports(Path(gaitcast.models.__file__).parent, "gaitcast.models")
    assert not {n for n in imported if n.startswith(("gaitcast.daemon", "gaitcast.clients"))}


def test_clients_and_protocol_import_without_numba_or_scipy():
    code = (
        "import sys, gaitcast.clients, gaitcast.protocol, gaitcast.cli, gaitcast.clients.subscriber, gaitcast.clients.cmd_tap, gaitcast.protocol.wire; "
        "bad = {'numba', 'scipy', 'numpy'} & set(sys.modules); assert not bad, bad"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr


def test_bundled_sample_is_installed():
    from gaitcast.models.motion.samples import resolve_bvh, sample_names

    assert "walk" in sample_names()
    assert Path(resolve_bvh("sample:walk")).stat().st_size > 100_000


def test_numba_caches_in_the_user_cache_not_in_site_packages(tmp_path):
    """Importing gaitcast points numba's cache at $XDG_CACHE_HOME/gaitcast/numba
    unless NUMBA_CACHE_DIR is set (a subprocess: the environment is read once)."""
    import os
    import subprocess
    import sys

    code = "import gaitcast, os; print(os.environ['NUMBA_CACHE_DIR'])"
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    out = subprocess.run([sys.executable, "-c", code], env=dict(env, XDG_CACHE_HOME=str(tmp_path)), capture_output=True, text=True, check=True)
    assert out.stdout.strip() == str(tmp_path / "gaitcast" / "numba") and (tmp_path / "gaitcast" / "numba").is_dir()
    out = subprocess.run([sys.executable, "-c", code], env=dict(env, NUMBA_CACHE_DIR=str(tmp_path / "mine")), capture_output=True, text=True, check=True)
    assert out.stdout.strip() == str(tmp_path / "mine")


def test_protocol_depends_on_nothing_of_the_models_daemon_or_clients():
    import gaitcast.protocol

    imported = _imports(Path(gaitcast.protocol.__file__).parent, "gaitcast.protocol")
    assert not {n for n in imported if n.startswith(("gaitcast.models", "gaitcast.daemon", "gaitcast.clients"))}


def test_python_children_start_through_python_command():
    """Every Python child of the package starts with ``-P`` (gaitcast.children.
    python_command), so no working directory can shadow the installed package."""
    import importlib

    offenders = []
    for package in ("gaitcast", "gaitcast.models", "gaitcast.daemon", "gaitcast.clients", "gaitcast.protocol"):
        for path in Path(importlib.import_module(package).__file__).parent.rglob("*.py"):
            for n, line in enumerate(path.read_text().splitlines(), 1):
                if "sys.executable" in line and not (path.name == "children.py" and '"-P"' in line):
                    offenders.append(f"{path.name}:{n}: {line.strip()}")
    assert not offenders, offenders


def test_a_python_child_imports_the_installed_package_even_from_the_checkout_root(project_root):
    """From the checkout's root, whose ``gaitcast/`` folder holds only the top
    package, a child without ``-P`` would import that folder (and fail on
    ``gaitcast.models`` after a regular install, as ``gaitcast bench`` did)."""
    from gaitcast.children import python_command

    code = "import gaitcast.models; print(gaitcast.models.__file__)"
    out = subprocess.run(python_command("-c", code), cwd=project_root, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == gaitcast.models.__file__


def test_clients_depend_on_protocol_only():
    import gaitcast.clients

    imported = _imports(Path(gaitcast.clients.__file__).parent, "gaitcast.clients")
    assert not {n for n in imported if n.startswith(("gaitcast.models", "gaitcast.daemon"))}
