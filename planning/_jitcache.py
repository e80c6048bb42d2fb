"""Keep numba's on-disk cache of this package consistent with its sources.

numba (``cache=True``) invalidates a cached function only when the file that defines it changes.
The engine in `planning.pomcp` inlines the models and the generator from other files, so an edit to
``planning/models/rocksample.py`` would otherwise leave a stale engine in the cache. On import,
this hashes every ``.py`` file of the package and, when the hash differs from the one recorded at
the last import, deletes the package's numba cache files (``*.nbi``, ``*.nbc`` in its
``__pycache__`` folders), so everything recompiles once. Only numba's default cache location
(beside the sources) is handled; with ``NUMBA_CACHE_DIR`` set, clear that folder after edits.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

_ROOT = Path(__file__).resolve().parent
_STAMP = _ROOT / "__pycache__" / "numba_sources.sha256"


def sources_hash() -> str:
    h = hashlib.sha256()
    for path in sorted(_ROOT.rglob("*.py")):
        h.update(str(path.relative_to(_ROOT)).encode())
        h.update(path.read_bytes())
    return h.hexdigest()


def clear_if_stale() -> bool:
    """Delete the package's numba cache if any source changed since the last import; True if so."""
    try:
        digest = sources_hash()
        if _STAMP.exists() and _STAMP.read_text().strip() == digest:
            return False
        for pattern in ("*.nbi", "*.nbc"):
            for f in _ROOT.rglob(f"__pycache__/{pattern}"):
                try:
                    f.unlink()
                except FileNotFoundError:
                    pass  # another process cleared it first
        _STAMP.parent.mkdir(exist_ok=True)
        tmp = _STAMP.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(digest)
        os.replace(tmp, _STAMP)
        return True
    except OSError:
        return False  # read-only install: numba's own per-file check is all we get
