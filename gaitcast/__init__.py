"""gaitcast: one IMU on the right shin -> a live full-body animation stream.

Sub-packages (each a folder of the repository, see ``design.md``):

- :mod:`gaitcast.models`   motion data, virtual IMU, features, training, the runtime
- :mod:`gaitcast.protocol` wire format and the 3-Space serial codec
- :mod:`gaitcast.daemon`   the long-running process
- :mod:`gaitcast.clients`  subscriber library and tools
"""

import os

__version__ = "0.1.0"


def _default_numba_cache() -> None:
    """Keep numba's compiled kernels in the user's cache directory
    (``$XDG_CACHE_HOME/gaitcast/numba``, else ``~/.cache/gaitcast/numba``) unless
    ``NUMBA_CACHE_DIR`` says where. numba's own default writes next to the
    installed sources, which a read-only install forbids and which leaves
    ``__pycache__`` folders behind in site-packages when the package is
    uninstalled (they then shadow a later editable install)."""
    if os.environ.get("NUMBA_CACHE_DIR"):
        return
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    path = os.path.join(base, "gaitcast", "numba")
    try:
        os.makedirs(path, exist_ok=True)
    except OSError:
        return  # numba falls back to its own locations
    if os.access(path, os.W_OK):
        os.environ["NUMBA_CACHE_DIR"] = path


_default_numba_cache()
