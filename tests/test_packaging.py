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
