"""File helpers shared by every writer and cache: atomic writes and the cache folder."""

from __future__ import annotations

import os
import uuid
from pathlib import Path

__all__ = ["atomic_write", "cache_directory", "CACHE_ENV", "DEFAULT_CACHE"]

CACHE_ENV = "SVO_INFER_CACHE"
"""Environment variable that overrides the cache folder."""
DEFAULT_CACHE = os.path.join(".cache", "svo_infer")
"""The cache folder when neither a path nor :data:`CACHE_ENV` is given (relative to the
working directory; git-ignored)."""


def atomic_write(path, write) -> Path:
    """Write ``path`` so that it is either absent, the old file or the complete new one.

    ``write(tmp)`` writes a temporary file in ``path``'s folder (created if missing; the name
    keeps ``path``'s suffix, so writers that pick a format from it still work); it is flushed
    to disk and renamed onto ``path`` with ``os.replace``. A failed ``write`` leaves no
    temporary file behind. Returns ``path`` as a :class:`~pathlib.Path`.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.{uuid.uuid4().hex[:8]}.tmp{path.suffix}")
    try:
        write(tmp)
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


def cache_directory(path=None) -> str:
    """The cache folder: ``path`` when given (not None or empty), else ``$SVO_INFER_CACHE``
    when set, else :data:`DEFAULT_CACHE` under the working directory (an absolute path).
    Not created here."""
    if path:
        return os.fspath(path)
    return os.environ.get(CACHE_ENV) or os.path.join(os.getcwd(), DEFAULT_CACHE)
