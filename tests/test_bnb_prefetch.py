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
    with pytest.warns(pf.ExactWorkerWarning, match="second process did not help"):
        r = reference_optimum(m, time_limit=1, tol=1e-9, exact_worker=True)
    assert _bnb._last_exact_pass.get("from_worker", 0) == 0, _bnb._last_exact_pass
    assert _bnb._last_exact_pass["worker"].startswith("failed"), _bnb._last_exact_pass
    assert r.check(m, exact_worker=False), r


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


def _wait(pre, n, seconds=60.0):
    t = time.perf_counter()
    while len(pre.done) < n and pre.failed is None and time.perf_counter() - t < seconds:
        time.sleep(0.02)


def test_worker_answers_false_inf_and_nothing_where_it_should():
    """Items with known answers: a prune that does not hold is False, an empty box's bound is inf, and an item
    the worker cannot read is left out of ``done`` (the pass computes it, and sees the error)."""
    m = binding_instance(2, S=3, A=2, frac=0.4)
    lo, hi = np.zeros((m.S, m.A)), np.ones((m.S, m.A))
    values = np.zeros(m.S)  # constraint values 0: no infeasibility follows from them
    empty_lo = lo.copy()
    empty_lo[0] = 0.9  # pi(0, .) >= 0.9 in both actions: no policy
    sol = _bnb.box_pi(m, m.costs, lo, hi)
    with Prefetch(m) as pre:
        pre.submit(1, PRUNE, (lo, hi, values))
        pre.submit(2, BOUND, (empty_lo, hi, 0.0, sol.values))
        pre.submit(3, BOUND, (lo, hi, 0.0, "not values"))
        pre.submit(4, BOUND, (lo, hi, 0.0, sol.values))
        _wait(pre, 3)
        assert pre.failed is None and pre.verified, pre.failed
        assert pre.done[1] is False and pre.done[2] == np.inf, pre.done
        assert 3 not in pre.done and pre.sent == 4, (pre.done, pre.sent)
        assert pre.done[4] == round_down(ExactBoxChecker(m).lagrangian_bound(lo, hi, 0.0, sol.values))


def test_a_worker_that_answers_out_of_turn_is_dropped(monkeypatch):
    import rcmdp_lp._bnb_prefetch as pf

    fake = ("import pickle, sys; sys.path[:] = pickle.load(sys.stdin.buffer); pickle.load(sys.stdin.buffer); "
            "from rcmdp_lp._bnb_prefetch import loaded_digests; out = sys.stdout.buffer; "
            "pickle.dump(loaded_digests(), out); out.flush(); key, kind, payload = pickle.load(sys.stdin.buffer); "
            "pickle.dump((key + 1, 123.0, None), out); out.flush(); sys.stdin.buffer.read()")
    monkeypatch.setattr(pf, "_BOOT", fake)
    monkeypatch.setattr(pf, "_digests_match", lambda theirs: None)  # the fake's own _BOOT differs (it is patched)
    m = binding_instance(2, S=3, A=2, frac=0.4)
    with Prefetch(m) as pre:
        pre.submit(7, PRUNE, (np.zeros((m.S, m.A)), np.ones((m.S, m.A)), np.zeros(m.S)))
        t = time.perf_counter()
        while pre.failed is None and time.perf_counter() - t < 30:
            time.sleep(0.02)
        assert pre.verified and pre.failed is not None and "out of turn" in pre.failed, pre.failed
        assert pre.done == {}, pre.done


def _copy_package(dst):
    import shutil
    from pathlib import Path

    import rcmdp_lp

    src = Path(rcmdp_lp.__file__).parent
    shutil.copytree(src, dst / "rcmdp_lp", ignore=shutil.ignore_patterns("__pycache__"))
    return dst / "rcmdp_lp"


def _copy_package_adding_one(dst):
    """A copy of the package in ``dst`` whose exact bounds are 1 too high (a worker running it is wrong)."""
    ex = _copy_package(dst) / "_bnb_exact.py"
    ex.write_text(ex.read_text() + "\n_orig = ExactCertificates.bound\nExactCertificates.bound = "
                  "lambda self, cert: _orig(self, cert) + 1.0\n")


def _worker_agrees_on_one_bound():
    """The worker runs this process's code: verified, and its value of one bound is this process's."""
    m = binding_instance(2, S=3, A=2, frac=0.4)
    lo, hi = np.zeros((m.S, m.A)), np.ones((m.S, m.A))
    sol = _bnb.box_pi(m, m.costs, lo, hi)
    with Prefetch(m) as pre:
        pre.submit(1, BOUND, (lo, hi, 0.0, sol.values))
        _wait(pre, 1)
        assert pre.failed is None and pre.verified, pre.failed
        assert pre.done[1] == round_down(ExactBoxChecker(m).lagrangian_bound(lo, hi, 0.0, sol.values))


def test_a_copy_of_the_package_in_the_working_directory_is_not_what_the_worker_runs(tmp_path, monkeypatch):
    """Regression (review of 2026-12-18): the worker was started with ``-m``, so a copy of ``rcmdp_lp`` in the
    working directory shadowed this process's, and its values were taken as proven. The copy here adds 1 to
    every bound; the worker must still run this process's code and agree with it."""
    _copy_package_adding_one(tmp_path)
    monkeypatch.chdir(tmp_path)
    _worker_agrees_on_one_bound()


def test_a_worker_that_loads_other_code_is_refused(tmp_path, monkeypatch):
    """Another copy of the package first on the path the worker gets: its digests differ, and none of its
    values is used; ``reference_optimum`` says so (a warning) and the bracket is as without the worker."""
    import sys
    from pathlib import Path

    import rcmdp_lp._bnb_prefetch as pf

    _copy_package_adding_one(tmp_path)
    # the worker's path puts this process's package folder first (below); a worker given another copy first
    # stands for one that imports other code anyway
    here = pf._worker_path()[0]
    assert (Path(here) / "rcmdp_lp" / "__init__.py").is_file(), here
    monkeypatch.setattr(pf, "_worker_path", lambda: [str(tmp_path)] + [p for p in sys.path])
    m = binding_instance(2, S=3, A=2, frac=0.4)
    with Prefetch(m) as pre:
        t = time.perf_counter()
        while pre.failed is None and time.perf_counter() - t < 30:
            time.sleep(0.02)
        assert not pre.verified and pre.failed is not None and "other code" in pre.failed, pre.failed
    with pytest.warns(pf.ExactWorkerWarning, match="runs other code than this process"):
        r = reference_optimum(m, time_limit=3, tol=1e-9, mccormick=True, exact_worker=True, exact_time=30)
    assert _bnb._last_exact_pass["from_worker"] == 0, _bnb._last_exact_pass
    assert r.lower <= r.upper and r.check(m), r


def test_code_digest_sees_code_and_constants_not_line_numbers():
    import types

    from rcmdp_lp._bnb_prefetch import code_digest

    def module(src):
        mod = types.ModuleType("rcmdp_lp._digest_probe")
        mod.__file__ = "/x/rcmdp_lp/_digest_probe.py"
        exec(compile(src, mod.__file__, "exec"), mod.__dict__)
        return mod

    base = "TOL = 1e-9\ndef f(x):\n    return x + 1\nclass C:\n    K = 2\n    def g(self):\n        return {1, 2}\n"
    d = code_digest(module(base))
    assert d == code_digest(module(base))
    assert d == code_digest(module("\n\n" + base))  # moved down two lines: the same code
    for changed in (base.replace("x + 1", "x + 2"), base.replace("1e-9", "1e-8"), base.replace("K = 2", "K = 3"),
                    base.replace("{1, 2}", "{1, 3}"), base + "def h():\n    pass\n"):
        assert code_digest(module(changed)) != d, changed


def test_a_proven_lower_end_above_the_certified_upper_end_is_an_error(monkeypatch):
    """Both ends are proven, so ``lower > upper`` means a proof is wrong: nothing is returned as a bracket."""
    from rcmdp_lp import SolverError

    m = binding_instance(2, S=3, A=2, frac=0.4)
    real = _bnb._exact_lower

    def too_high(*a, **k):
        lower, root, check = real(*a, **k)
        return lower + 10.0, root, check

    monkeypatch.setattr(_bnb, "_exact_lower", too_high)
    with pytest.raises(SolverError, match="internal inconsistency: the proven lower end"):
        reference_optimum(m, time_limit=2, tol=1e-9, exact_worker=False)


def test_the_check_takes_the_workers_values_and_gets_the_same_verdict():
    """``verify_lower_proof`` with a second process that has every certificate: nothing but the root's
    certificate is computed here, and the re-derived lower end is the one computed without it, bit for bit."""
    from rcmdp_lp._bnb_proof import proof_items, verify_lower_proof

    m = binding_instance(2, S=3, A=2, frac=0.4)
    r = reference_optimum(m, time_limit=3, tol=1e-9, mccormick=True, exact_worker=False)
    proof = r.lower_proof
    assert proof is not None and proof.nodes > 1, r
    checkers = _bnb._proof_checkers(m)
    calls = []

    def counting(k):
        real = checkers(k)

        class Spy:
            def __getattr__(self, name):
                f = getattr(real, name)
                return lambda *a, **kw: (calls.append((k, name)), f(*a, **kw))[1]

        return None if real is None else Spy()

    alone = verify_lower_proof(m, proof, checkers, None, None)
    with Prefetch(m) as pre:
        for item in proof_items(proof):
            pre.submit(*item)
        _wait(pre, len(pre._keys), seconds=120)
        assert pre.failed is None and len(pre.done) == len(pre._keys) > 0, (pre.failed, len(pre.done))
        helped = verify_lower_proof(m, proof, counting, None, None, lambda: pre)
    assert helped == alone and alone >= r.lower, (helped, alone, r.lower)
    # only the root's certificate is computed here: the worker starts once it holds
    computed = [c for c in calls if c[1] in ("bound", "lagrangian_bound", "infeasible")]
    assert len(computed) == 1, computed[:5]


def test_prefetch_get_takes_back_what_is_queued():
    """``Prefetch.get`` of a queued item takes it back (the caller computes it, the worker never does); of a
    done one it is the worker's value."""
    m = binding_instance(2, S=3, A=2, frac=0.4)
    lo, hi = np.zeros((m.S, m.A)), np.ones((m.S, m.A))
    sol = _bnb.box_pi(m, m.costs, lo, hi)
    with Prefetch(m) as pre:
        for key in range(1, 4):
            pre.submit(key, BOUND, (lo, hi, 0.0, sol.values))
        assert pre.get(3) is None  # queued (the worker is still starting): taken back
        _wait(pre, 2)
        time.sleep(0.5)
        assert set(pre.done) == {1, 2} and pre.sent == 2, (pre.done, pre.sent)
        assert pre.get(1) == pre.done[1]


def test_check_reference_exact_worker_flag_reaches_check(tmp_path, capsys, monkeypatch):
    from rcmdp_lp import Reference, cli, save_model, save_reference

    m = binding_instance(2, S=3, A=2, frac=0.4)
    r = reference_optimum(m, time_limit=2, tol=1e-9, exact_worker=False)
    mf, rf = save_model(m, tmp_path / "m.json"), tmp_path / "r.npz"
    save_reference(r, rf)
    seen = []
    real = Reference.check

    def spy(self, *a, **k):
        seen.append(k.get("exact_worker"))
        return real(self, *a, **k)

    monkeypatch.setattr(Reference, "check", spy)
    for flags in ((), ("--exact-worker", "on"), ("--exact-worker", "off")):
        assert cli.main(["check-reference", str(mf), str(rf), *flags]) == 0
        capsys.readouterr()
    assert seen == [None, True, False], seen
    assert cli.main(["check-reference", str(mf), str(rf), "--exact-worker", "maybe"]) == 2
    assert "--exact-worker" in capsys.readouterr().err
    with pytest.raises(ValueError, match="`exact_worker` must be a bool or None"):
        real(r, m, exact_worker="yes")


def test_a_source_file_changed_since_import_refuses_the_worker(monkeypatch):
    """Review of 2026-12-18: the code digest does not see every change (default arguments, dicts of
    constants); the source files' SHA-256 and their state at import do. A file whose recorded state differs
    (as after an edit or a checkout during a long run) refuses the worker."""
    import os

    import rcmdp_lp._bnb_exact as ex
    import rcmdp_lp._bnb_prefetch as pf

    path = os.path.abspath(ex.__file__)
    assert path in pf._SOURCES_AT_IMPORT
    monkeypatch.setitem(pf._SOURCES_AT_IMPORT, path, (0, 0))
    m = binding_instance(2, S=3, A=2, frac=0.4)
    with Prefetch(m) as pre:
        t = time.perf_counter()
        while pre.failed is None and time.perf_counter() - t < 30:
            time.sleep(0.02)
        assert not pre.verified and "changed since this process imported it" in (pre.failed or ""), pre.failed


def test_the_check_starts_its_worker_only_for_a_well_formed_tree_and_waits_no_longer_than_its_deadline():
    """A hostile tree refused at its root never starts the worker; ``time_limit`` bounds a replay whose
    worker is stuck on an item (``Prefetch.get`` waits at most until the deadline)."""
    import dataclasses
    import os
    import signal

    from rcmdp_lp._bnb_proof import verify_lower_proof

    m = binding_instance(2, S=3, A=2, frac=0.4)
    r = reference_optimum(m, time_limit=3, tol=1e-9, mccormick=True, exact_worker=False)
    proof = r.lower_proof
    checkers = _bnb._proof_checkers(m)
    started = []
    bad = dataclasses.replace(proof, split=np.where(np.isnan(proof.split), proof.split, proof.split + 7.0))
    assert verify_lower_proof(m, bad, checkers, None, None, lambda: started.append(1)) == -np.inf
    assert not started, "a worker was started for a tree refused at its root"
    with Prefetch(m) as pre:
        t = time.perf_counter()
        while not pre.verified and time.perf_counter() - t < 30:
            time.sleep(0.02)
        os.kill(pre._proc.pid, signal.SIGSTOP)  # stuck: the item in flight never comes back
        try:
            t = time.perf_counter()
            v = verify_lower_proof(m, proof, checkers, None, time.perf_counter() + 1.0, lambda: pre)
            took = time.perf_counter() - t
        finally:
            os.kill(pre._proc.pid, signal.SIGCONT)
    assert took < 4.0, took  # not the 10 s of the default wait
    assert v == -np.inf or v >= r.lower, v


_SILENT = ("import pickle, sys, time; sys.path[:] = pickle.load(sys.stdin.buffer); pickle.load(sys.stdin.buffer); "
           "from rcmdp_lp._bnb_prefetch import loaded_digests; out = sys.stdout.buffer; "
           "pickle.dump(loaded_digests(), out); out.flush(); pickle.load(sys.stdin.buffer); time.sleep(3600)")


def test_a_stalled_worker_is_stopped_and_named(monkeypatch):
    """Regression (exact-worker robustness review): a worker stopped on its item (SIGSTOP, swapped out,
    deadlocked) was never noticed: each wait for it took its full 10 s and ``failed`` stayed None, so the caller
    went on without it silently. Past the stall limit ``get`` stops it and says why; a caller's shorter wait
    only returns None."""
    import os
    import signal

    import rcmdp_lp._bnb_prefetch as pf

    monkeypatch.setattr(pf, "STALL_FIRST_SECONDS", 1.0)
    monkeypatch.setattr(pf, "_digests_match", lambda theirs: None)  # a patched constant changes the digest
    m = binding_instance(2, S=3, A=2, frac=0.4)
    lo, hi = np.zeros((m.S, m.A)), np.ones((m.S, m.A))
    with Prefetch(m) as pre:
        t = time.perf_counter()
        while not pre.verified and pre.failed is None and time.perf_counter() - t < 60:
            time.sleep(0.02)
        assert pre.verified, pre.failed
        os.kill(pre._proc.pid, signal.SIGSTOP)
        try:
            pre.submit(5, PRUNE, (lo, hi, np.zeros(m.S)))
            t = time.perf_counter()
            while pre._inflight != 5 and time.perf_counter() - t < 10:
                time.sleep(0.005)
            assert pre._inflight == 5
            assert pre.get(5, wait=0.1) is None and pre.failed is None  # the caller's wait: no verdict on the worker
            pre._claimed.discard(5)
            t = time.perf_counter()
            assert pre.get(5, wait=10.0) is None
            took = time.perf_counter() - t
        finally:
            try:
                os.kill(pre._proc.pid, signal.SIGCONT)
            except ProcessLookupError:
                pass
        assert took < 3.0, took  # the stall limit (1 s here), not the caller's 10 s
        assert pre.failed is not None and "stalled" in pre.failed, pre.failed
        assert pre._proc.poll() is not None  # stopped
        assert pre.get(6) is None  # and nothing more is waited for


def test_the_search_waits_for_a_silent_worker_no_longer_than_its_exact_pass(monkeypatch):
    """Regression (same review): the search's exact pass waited up to 10 s for the worker's item in flight
    whatever its own time (a stopped worker turned a 10 s run into 20 s); the wait is bounded by the pass's
    time, and the bracket is the one without the worker."""
    import rcmdp_lp._bnb_prefetch as pf

    monkeypatch.setattr(pf, "_BOOT", _SILENT)
    monkeypatch.setattr(pf, "_digests_match", lambda theirs: None)  # the fake's own _BOOT differs (it is patched)
    m = binding_instance(2, S=3, A=2, frac=0.4)
    t = time.perf_counter()
    r = reference_optimum(m, time_limit=2, exact_time=1.0, tol=1e-9, mccormick=True, exact_worker=True)
    took = time.perf_counter() - t
    assert took < 2 + 1 + 4.0, took  # before: the worker's 10 s wait on top of the exact pass's 1 s
    assert r.check(m), r
    ref = reference_optimum(m, time_limit=2, tol=1e-9, mccormick=True, exact_worker=False)
    assert r.lower <= ref.upper + 1e-9 and ref.lower <= r.upper + 1e-9



def test_the_worker_imports_this_package_after_a_chdir(tmp_path, monkeypatch):
    """Regression (exact-worker robustness review): with a relative ``sys.path`` entry (``''``, ``python -c``) and
    an ``os.chdir`` after import, the worker resolved the entry against the new folder and imported another
    copy of the package, refused by its digest (no help, a second of CPU). Its path now starts with the folder
    this package was imported from, and every entry is absolute."""
    import sys

    _copy_package_adding_one(tmp_path)  # another copy in the folder the process moves to
    monkeypatch.setattr(sys, "path", [""] + [p for p in sys.path if p])
    monkeypatch.chdir(tmp_path)
    _worker_agrees_on_one_bound()
    from rcmdp_lp._bnb_prefetch import _worker_path

    assert all(__import__("os").path.isabs(p) for p in _worker_path())


def test_the_worker_runs_with_the_parents_optimize_flag():
    """Regression (same review): under ``python -O`` the worker was started without ``-O``, so its compiled code
    (hence its digest) differed and it was refused on every call; it now gets the same flag."""
    import subprocess
    import sys
    from pathlib import Path

    code = ("import sys, time; sys.path.insert(0, %r); from strategies import binding_instance; "
            "from rcmdp_lp._bnb_prefetch import Prefetch; m = binding_instance(2, S=3, A=2, frac=0.4); pre = Prefetch(m); "
            "t = time.perf_counter()\n"
            "while not pre.verified and pre.failed is None and time.perf_counter() - t < 60: time.sleep(0.02)\n"
            "print(sys.flags.optimize, pre.verified, pre.failed); pre.close()") % str(Path(__file__).parent)
    r = subprocess.run([sys.executable, "-O", "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and r.stdout.split() == ["1", "True", "None"], (r.stdout, r.stderr[-1500:])
