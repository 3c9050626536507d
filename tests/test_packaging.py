"""Every package directory is listed in pyproject.toml (a non-editable install would silently miss one)."""

from __future__ import annotations

import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_every_package_directory_is_installed():
    listed = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    found = {".".join(p.parent.relative_to(ROOT).parts)
             for top in ("rcmdp_lp", "rcmdp_pg") for p in (ROOT / top).rglob("__init__.py")}
    assert found == listed, f"in the tree but not in pyproject: {sorted(found - listed)}; " \
                            f"listed but missing: {sorted(listed - found)}"


def test_numba_cache_folder_choice(tmp_path):
    """Regression (packaging review): a read-only install with a read-only home raised numba's "cannot cache
    function" at import, so even ``rcmdp --help`` failed. The choice: the user's ``NUMBA_CACHE_DIR`` is kept;
    numba's own places (the package's ``__pycache__``, then the user cache) are used when writable; otherwise a
    private folder under the temporary directory."""
    import os

    from rcmdp_lp._numba_cache import choose_cache_dir

    pkg = tmp_path / "rcmdp_lp"
    (pkg / "sets").mkdir(parents=True)
    yes, no = (lambda d: True), (lambda d: False)
    assert choose_cache_dir({"NUMBA_CACHE_DIR": "/mine"}, pkg, writable=no) is None
    assert choose_cache_dir({}, pkg, writable=yes) is None
    user = tmp_path / "user"
    only_user = lambda d: str(d).startswith(str(user))  # noqa: E731
    assert choose_cache_dir({}, pkg, writable=only_user, user_cache=lambda: user) is None
    got = choose_cache_dir({}, pkg, writable=no, user_cache=lambda: user)
    assert got is not None and Path(got).name.startswith("rcmdp-numba-"), got
    assert Path(got).parent == Path(__import__("tempfile").gettempdir()), got
    # the real probe: a folder it cannot create is not writable, one it can is (and nothing is left in it)
    from rcmdp_lp._numba_cache import _writable

    assert _writable(tmp_path / "new") and list((tmp_path / "new").iterdir()) == []
    # with the real probe: a package not installed beside it is not probed (its folder would be created)
    assert choose_cache_dir({}, pkg) is None and (pkg / "sets" / "__pycache__").is_dir()
    assert not (tmp_path / "rcmdp_pg").exists()
    (tmp_path / "file").write_text("x")
    assert not _writable(tmp_path / "file" / "sub")


def test_read_only_install_imports(tmp_path):
    """End to end: the package copied to a read-only folder, a read-only home, and the permission override
    dropped (``setpriv``; skipped where it is missing or cannot drop it): ``import rcmdp_lp`` works and numba
    caches in the private folder under ``TMPDIR``."""
    import os
    import shutil
    import subprocess
    import sys

    import pytest

    if shutil.which("setpriv") is None:
        pytest.skip("setpriv is not installed")
    src = tmp_path / "src"
    for top in ("rcmdp_lp", "rcmdp_pg"):
        shutil.copytree(ROOT / top, src / top, ignore=shutil.ignore_patterns("__pycache__"))
    home, tmp = tmp_path / "home", tmp_path / "tmp"
    home.mkdir()
    tmp.mkdir()
    drop = ["setpriv", "--inh-caps=-dac_override,-dac_read_search", "--bounding-set=-dac_override,-dac_read_search",
            "--"]
    env = {"PATH": os.environ.get("PATH", ""), "HOME": str(home), "TMPDIR": str(tmp), "PYTHONPATH": str(src)}
    for p in [src, home, *src.rglob("*")]:
        p.chmod(p.stat().st_mode & ~0o222)
    try:
        probe = subprocess.run(drop + ["touch", str(home / "probe")], env=env, capture_output=True)
        if probe.returncode == 0:
            pytest.skip("setpriv cannot drop the permission override here")
        r = subprocess.run(drop + [sys.executable, "-c", "import os, rcmdp_lp; print(os.environ['NUMBA_CACHE_DIR'])"],
                           env=env, capture_output=True, text=True, timeout=300, cwd=tmp_path)
        assert r.returncode == 0, r.stderr[-2000:]
        assert r.stdout.strip() == str(tmp / f"rcmdp-numba-{os.getuid()}"), r.stdout
    finally:
        for p in [src, home, *src.rglob("*")]:
            p.chmod(p.stat().st_mode | 0o200)
