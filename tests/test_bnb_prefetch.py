"""The exact pass's second process (``rcmdp_lp._bnb_prefetch``, ``reference_optimum(exact_worker=...)``).

The worker must return exactly what the exact pass computes itself, for every kind of item; a search that
uses it must still give a bracket that ``check`` re-proves; a worker that cannot start or dies must leave
the result as it would be without it.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from rcmdp_lp import reference_optimum
from rcmdp_lp import _bnb
from rcmdp_lp._bnb_exact import MC, ExactBoxChecker, round_down
from rcmdp_lp._bnb_mccormick import MC_KERNEL, ExactMcCormick, mccormick_bound
from rcmdp_lp._bnb_prefetch import BOUND, PRUNE, Prefetch

from strategies import binding_instance


def _items(m, proof, most=40):
    """``(key, kind, payload)`` for the certificates of a kept proof: McCormick, Lagrangian and prunes."""
    out = []
    for j in range(len(proof.cert_node)):
        i = int(proof.cert_node[j])
        lo, hi = proof.lo[i], proof.hi[i]
        k = int(proof.cert_kernel[j])
        pruned = bool(np.any(proof.pruned[proof.cert == j]))
        if k == MC_KERNEL:
            out.append((j, BOUND, (lo, hi, MC, proof.mc_data[int(proof.cert_mc[j])])))
        elif pruned:
            out.append((j, PRUNE, (lo, hi, proof.cert_values[j])))
        elif k == -1:
            out.append((j, BOUND, (lo, hi, float(proof.cert_lam[j]), proof.cert_values[j])))
    kinds = {kind: [x for x in out if _kind(x) == kind][:most] for kind in ("lagrangian", "mccormick", "prune")}
    return [x for xs in kinds.values() for x in xs]


def _kind(item):
    """``"prune"``, ``"mccormick"`` or ``"lagrangian"``."""
    _, kind, payload = item
    return "prune" if kind == PRUNE else ("mccormick" if isinstance(payload[2], str) else "lagrangian")


def _direct(m, kind, payload, X, XM):
    if kind == PRUNE:
        return bool(X.infeasible(*payload))
    lo, hi, lam, data = payload
    b = XM.bound(lo, hi, data) if isinstance(lam, str) else X.lagrangian_bound(*payload)
    return np.inf if b is None else round_down(b)


def test_worker_values_equal_the_exact_pass_own():
    """Every value the worker returns equals, bit for bit, what this process computes from the same item."""
    m = binding_instance(2, S=3, A=2, frac=0.4)
    r = reference_optimum(m, time_limit=2, tol=1e-9, mccormick=True, exact_worker=False)
    items = _items(m, r.lower_proof)
    # McCormick certificates of boxes around a policy, made here (the search's own depend on its timing)
    pi = np.random.default_rng(0).dirichlet(np.ones(m.A), size=m.S)
    for w in (1.0, 0.3, 0.1, 0.03):
        lo, hi = np.clip(pi - w, 0, 1), np.clip(pi + w, 0, 1)
        b = mccormick_bound(m, lo, hi, pi)
        if b.data is not None:
            items.append((10**6 + len(items), BOUND, (lo, hi, MC, b.data)))
    kinds = {_kind(x) for x in items}
    assert {"lagrangian", "mccormick"} <= kinds, kinds  # the items exercise both bounds
    X, XM = ExactBoxChecker(m), ExactMcCormick(m)
    with Prefetch(m) as pre:
        for key, kind, payload in items:
            pre.submit(key, kind, payload)
        pre.submit(items[0][0], items[0][1], items[0][2])  # a repeated key is not sent twice
        t = time.perf_counter()
        while len(pre.done) < len(items) and pre.failed is None and time.perf_counter() - t < 120:
            time.sleep(0.05)
        assert pre.failed is None, pre.failed
        assert len(pre.done) == len(items) and pre.sent == len(items), (len(pre.done), pre.sent, len(items))
        for key, kind, payload in items:
            want = _direct(m, kind, payload, X, XM)
            assert pre.done[key] == want, (key, kind, pre.done[key], want)
        assert _children_named("_bnb_prefetch"), "the worker is not visible as a child process"
    assert not _children_named("_bnb_prefetch"), "close() left the worker running"


def test_search_with_the_worker_checks_and_uses_it():
    """A search whose exact pass takes values from the worker: the bracket re-proves, and values were taken."""
    m = binding_instance(2, S=3, A=2, frac=0.4)
    r = reference_optimum(m, time_limit=3, tol=1e-9, mccormick=True, exact_worker=True, exact_time=30)
    stats = dict(_bnb._last_exact_pass)
    assert r.lower_check in ("exact-bnb", "exact-partial"), r.lower_check
    assert stats["from_worker"] > 0, stats
    assert r.lower <= r.upper and r.check(m), r
    assert not _children_named("_bnb_prefetch"), "the worker process outlived the search"


def _children_named(name):
    """This process's live (not zombie) children whose command line holds ``name`` (Linux /proc)."""
    import os
    from pathlib import Path

    out = []
    for d in Path("/proc").glob("[0-9]*"):
        try:
            stat = (d / "stat").read_text().rsplit(")", 1)[1].split()
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if int(stat[1]) == os.getpid() and stat[0] != "Z" and name in cmd:
            out.append(cmd)
    return out


def test_a_worker_that_cannot_run_changes_nothing(monkeypatch):
    """A worker that exits at once: the exact pass does all the work itself and the bracket still re-proves."""
    import rcmdp_lp._bnb_prefetch as pf

    monkeypatch.setattr(pf.sys, "executable", "/bin/true")
    m = binding_instance(7, S=2, A=2, frac=0.3)
    r = reference_optimum(m, time_limit=1, tol=1e-9, exact_worker=True)
    assert _bnb._last_exact_pass.get("from_worker", 0) == 0, _bnb._last_exact_pass
    assert r.check(m), r


def test_exact_worker_is_validated():
    m = binding_instance(7, S=2, A=2, frac=0.3)
    with pytest.raises(ValueError, match="`exact_worker` must be a bool or None"):
        reference_optimum(m, time_limit=1, exact_worker="yes")


def test_no_worker_in_a_frozen_app(monkeypatch):
    """A frozen application's ``sys.executable`` is the application itself: no worker is started from it."""
    import rcmdp_lp._bnb_prefetch as pf

    monkeypatch.setattr(pf.sys, "frozen", True, raising=False)
    m = binding_instance(7, S=2, A=2, frac=0.3)
    with pytest.raises(RuntimeError, match="no Python interpreter"):
        Prefetch(m)
