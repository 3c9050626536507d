"""Where numba caches the package's compiled kernels: a writable place, chosen before the first kernel.

The kernels are compiled with ``@njit(cache=True)``. numba writes its cache next to the source
(``__pycache__``) or, when that folder is read-only, in the user's cache folder (``~/.cache/numba``); when
neither is writable it raises ``RuntimeError: cannot cache function ...`` at import time, so a read-only
install with a read-only home could not even print ``rcmdp --help``. :func:`ensure_cache_dir` runs before
any kernel module is imported: unless the user chose a folder (``NUMBA_CACHE_DIR``), it checks that one of
numba's two places is writable and otherwise points numba at a private folder under the system's temporary
directory (``rcmdp-numba-<uid>``), where the kernels are compiled once per machine and reused.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Callable

__all__ = ["ensure_cache_dir", "choose_cache_dir"]


def _writable(folder: Path) -> bool:
    """True when a file can be created in ``folder`` (made if missing, as numba would); nothing else is left."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=folder):
            pass
        return True
    except OSError:
        return False


def _user_cache() -> Path:
    """numba's user-wide cache folder (its ``_UserWideCacheLocator``: ``$XDG_CACHE_HOME`` or ``~/.cache``)."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "numba"


def choose_cache_dir(env: dict[str, str], package: Path, *, writable: Callable[[Path], bool] = _writable,
                     user_cache: Callable[[], Path] = _user_cache) -> str | None:
    """The folder to give numba, or None when numba's own choice works.

    None when ``env`` sets ``NUMBA_CACHE_DIR`` (the user's choice is kept), when every folder with compiled
    kernels (``rcmdp_lp``, ``rcmdp_lp/sets``, ``rcmdp_pg``) can hold a ``__pycache__`` (numba's first place) or when the user cache folder is writable (its
    second); otherwise ``<tempdir>/rcmdp-numba-<uid>``.
    """
    if env.get("NUMBA_CACHE_DIR"):
        return None
    # the folders holding compiled kernels: rcmdp_lp, rcmdp_lp/sets and rcmdp_pg (installed beside it)
    kernel_dirs = (package / "__pycache__", package / "sets" / "__pycache__", package.parent / "rcmdp_pg" / "__pycache__")
    if all(writable(d) for d in kernel_dirs if d.parent.is_dir()):  # never makes a package folder
        return None
    if writable(user_cache()):
        return None
    uid = os.getuid() if hasattr(os, "getuid") else "user"
    return str(Path(tempfile.gettempdir()) / f"rcmdp-numba-{uid}")


def ensure_cache_dir() -> str | None:
    """Apply :func:`choose_cache_dir` to this process (environment and, if numba is loaded, its config)."""
    folder = choose_cache_dir(dict(os.environ), Path(__file__).resolve().parent)
    if folder is None:
        return None
    os.environ["NUMBA_CACHE_DIR"] = folder
    import sys

    nb_config = sys.modules.get("numba.core.config")
    if nb_config is not None:  # numba was imported before this package: its config read the environment already
        nb_config.CACHE_DIR = folder
    return folder
