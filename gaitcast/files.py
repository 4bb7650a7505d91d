"""Small file-system helpers shared by the recorder of the daemon and the BVH
recorder of the clients (stdlib only)."""

from __future__ import annotations

import os


def fsync_directory(folder: str) -> None:
    """Make new or renamed directory entries in ``folder`` durable (best effort:
    not every file system allows fsync on a directory)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)
