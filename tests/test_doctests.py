"""Every docstring example of the two packages runs as written (the documentation ships with the code).

Each module's examples run through ``doctest`` with the module's own names available (as
``doctest.testmod`` does). The public API's examples (``rcmdp_lp.__all__``, ``rcmdp_pg.__all__``) run
again with no names at all: a user pastes them into a fresh interpreter, so they must import what they use."""

from __future__ import annotations

import doctest
import importlib
import inspect
import pkgutil

import pytest

import rcmdp_lp
import rcmdp_pg

_FLAGS = doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE


def _modules() -> list[str]:
    out = []
    for pkg in (rcmdp_lp, rcmdp_pg):
        for info in pkgutil.walk_packages(pkg.__path__, pkg.__name__ + "."):
            if not info.name.endswith("__main__"):
                out.append(info.name)
    return sorted(out)


def _run(tests) -> None:
    runner = doctest.DocTestRunner(optionflags=_FLAGS)
    for test in tests:
        if not test.examples:
            continue
        out: list[str] = []
        res = runner.run(test, out=out.append)
        assert res.failed == 0, "".join(out)[:4000]


@pytest.mark.parametrize("name", _modules())
def test_module_examples_run(name):
    mod = importlib.import_module(name)
    _run(doctest.DocTestFinder().find(mod, name))


def _public() -> list[tuple[str, object]]:
    out = []
    for pkg in (rcmdp_lp, rcmdp_pg):
        for n in pkg.__all__:
            obj = getattr(pkg, n)
            if inspect.isfunction(obj) or inspect.isclass(obj):
                out.append((f"{pkg.__name__}.{n}", obj))
    return out


@pytest.mark.parametrize("name, obj", _public(), ids=[n for n, _ in _public()])
def test_public_examples_are_self_contained(name, obj):
    tests = doctest.DocTestFinder(recurse=False).find(obj, name, globs={})
    _run(tests)
