"""Owner-only files and folders: the database, its log and every export hold participant
codes and consent records, so they are created readable by their owner only.

The modes are set with ``fchmod`` / ``chmod`` after creation, so they do not depend on the
process's umask. SQLite creates the ``-wal`` and ``-shm`` files with the database file's
own mode, so an owner-only database gets an owner-only log.
"""

from __future__ import annotations

import os
from pathlib import Path

#: Mode of a private file (rw-------) and of a private folder (rwx------).
FILE_MODE = 0o600
DIR_MODE = 0o700


def create_private_file(path: Path) -> None:
    """Create ``path`` empty and owner-only; an existing file is made owner-only too (it is
    about to be overwritten with private data)."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT, FILE_MODE)
    try:
        os.fchmod(fd, FILE_MODE)
    finally:
        os.close(fd)


def make_private_dir(path: Path) -> bool:
    """Create the folder ``path`` (and its parents) owner-only; True if it was created.
    An existing folder is left as it is (it may be the user's own)."""
    if path.is_dir():
        return False
    path.mkdir(parents=True, mode=DIR_MODE)
    os.chmod(path, DIR_MODE)
    return True
