"""The exact pass on a second core while the branch and bound runs (internal; docs/reference.md).

The lower end of :func:`rcmdp_lp.reference_optimum` is re-derived in exact rational arithmetic after the
search (``rcmdp_lp._bnb._exact_lower``): every certificate of the tree it replays costs 5-70 ms there, and
when the time for it runs out the lower end is only the replayed frontier's (``"exact-partial"``). The
search itself runs on one core. :class:`Prefetch` starts a second Python process (``python -m
rcmdp_lp._bnb_prefetch``, a clean interpreter: nothing of the caller's ``__main__`` is imported) that
re-derives the tree's certificates in the order the search makes them, from the root down, while the
search goes on and then beside the replay. The replay takes each value from it when it is there and
computes it itself when it is not, so the lower end is the same function of the tree as without it, only
reached sooner.

What the worker computes is what the replay would: the same function,
:class:`rcmdp_lp._bnb_exact.ExactCertificates`, on the same model (pickled: the same floats). The two processes talk through pipes in pickle frames, one item at a time, fed by a thread of
the search's process (it waits on the pipe, not on the CPU). Any failure of the worker (it cannot start,
dies, answers out of turn) ends the prefetch and leaves the replay to do all the work, as without it.
"""

from __future__ import annotations

import os
import pickle
import subprocess
import sys
import threading
from collections import deque
from typing import Any

__all__ = ["Prefetch", "cores"]

#: Item kinds: a certificate of the search, Lagrangian ``(lo, hi, lam, values)`` or McCormick ``(lo, hi, MC,
#: data)``, and a prune ``(lo, hi, constraint values)``
#: (:class:`rcmdp_lp._bnb_exact.ExactCertificates`).
BOUND, PRUNE = 0, 1


def cores() -> int:
    """The cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # pragma: no cover - not Linux
        return os.cpu_count() or 1


class Prefetch:
    """A worker process re-deriving certificates exactly, fed in the order :meth:`submit` receives them.

    ``done[key]`` is the float lower bound (rounded down; ``inf``: the box holds no policy) of a bound
    item, or whether a prune is proven. ``submit`` never blocks; :meth:`close` stops the worker.
    """

    def __init__(self, model: Any) -> None:
        self.done: dict[int, Any] = {}
        self.sent = 0
        self.failed: str | None = None
        self._todo: deque = deque()
        self._keys: set[int] = set()
        self._wake = threading.Event()
        self._closed = False
        if getattr(sys, "frozen", False) or not sys.executable:  # no Python interpreter to start (a frozen app)
            raise RuntimeError("no Python interpreter for the worker")
        env = dict(os.environ, PYTHONHASHSEED="0", OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1",
                   MKL_NUM_THREADS="1", NUMBA_NUM_THREADS="1")
        self._proc = subprocess.Popen([sys.executable, "-m", "rcmdp_lp._bnb_prefetch"], stdin=subprocess.PIPE,
                                      stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, env=env)
        try:
            pickle.dump(model, self._proc.stdin, protocol=pickle.HIGHEST_PROTOCOL)
            self._proc.stdin.flush()
        except BaseException:  # the worker died at once: reap it, and let the caller go on without it
            self._proc.kill()
            self._proc.wait()
            raise
        self._thread = threading.Thread(target=self._feed, name="rcmdp-exact-prefetch", daemon=True)
        self._thread.start()

    def submit(self, key: int, kind: int, payload: tuple) -> None:
        """Queue one item (once per key)."""
        if self._closed or self.failed is not None or key in self._keys:
            return
        self._keys.add(key)
        self._todo.append((key, kind, payload))
        self._wake.set()

    def _feed(self) -> None:
        try:
            while not self._closed:
                if not self._todo:
                    self._wake.wait(0.5)
                    self._wake.clear()
                    continue
                key, kind, payload = self._todo.popleft()
                pickle.dump((key, kind, payload), self._proc.stdin, protocol=pickle.HIGHEST_PROTOCOL)
                self._proc.stdin.flush()
                self.sent += 1
                got_key, value = pickle.load(self._proc.stdout)
                if got_key != key:
                    raise RuntimeError("the worker answered out of turn")
                if value is not None:  # None: the worker could not decide it (the replay will)
                    self.done[key] = value
        except Exception as exc:  # noqa: BLE001 - the replay does the work itself then
            if not self._closed:
                self.failed = f"{type(exc).__name__}: {exc}"

    def close(self) -> None:
        """Stop the worker (idempotent)."""
        if self._closed:
            return
        self._closed = True
        self._wake.set()
        try:
            self._proc.kill()
        except OSError:  # pragma: no cover - already gone
            pass
        for f in (self._proc.stdin, self._proc.stdout):
            try:
                f.close()
            except OSError:  # pragma: no cover
                pass
        self._proc.wait()
        self._thread.join(timeout=5.0)

    def __enter__(self) -> Prefetch:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def _serve() -> None:  # pragma: no cover - runs in the worker process (tested through reference_optimum)
    from ._bnb_exact import ExactCertificates

    inp, out = sys.stdin.buffer, sys.stdout.buffer
    X = ExactCertificates(pickle.load(inp))
    while True:
        try:
            key, kind, payload = pickle.load(inp)
        except EOFError:
            return
        try:
            value: Any = X.prune(payload) if kind == PRUNE else X.bound(payload)
        except Exception:  # noqa: BLE001 - not decided here: the replay computes it (and sees the error)
            value = None
        pickle.dump((key, value), out, protocol=pickle.HIGHEST_PROTOCOL)
        out.flush()


if __name__ == "__main__":  # pragma: no cover
    _serve()
