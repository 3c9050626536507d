"""The exact pass on a second core while the branch and bound runs (internal; docs/reference.md).

The lower end of :func:`rcmdp_lp.reference_optimum` is re-derived in exact rational arithmetic after the
search (``rcmdp_lp._bnb._exact_lower``): every certificate of the tree it replays costs 5-70 ms there, and
when the time for it runs out the lower end is only the replayed frontier's (``"exact-partial"``). The
search itself runs on one core. :class:`Prefetch` starts a second Python process that re-derives the
tree's certificates in the order the search makes them, from the root down, while the search goes on and
then beside the replay. The replay takes each value from it when it is there and computes it itself when
it is not (:meth:`Prefetch.get`: an item still queued is taken back from the worker, so nothing is
computed twice). ``Reference.check`` uses it the same way for a kept tree
(:func:`rcmdp_lp._bnb_proof.proof_items`, deepest certificates first).

The worker is trusted with proofs, so it must run *this* process's code:

- it is started as ``python -P -c <bootstrap>`` (``-P``: the working directory is not put on its path, a
  clean interpreter: nothing of the caller's ``__main__`` is imported) and given this process's
  ``sys.path`` before it imports anything of ``rcmdp_lp``;
- it then reports a digest of every ``rcmdp_lp`` module it has loaded (:func:`code_digest`: its file, the
  compiled code of its functions and classes, and its simple constants; and the SHA-256 of its source
  file) with the versions of Python, numpy, scipy, python-flint and numba, and this process compares each
  with its own. Any difference (another copy of the package found first, another numpy) and the worker is
  refused: no value of it is used. So is a source file whose size or modification time is not what it
  was when this process imported the package (``_SOURCES_AT_IMPORT``): after an edit or a checkout the
  file's hash describes what the worker loaded, not what this process runs. A module the worker loads
  later is reported with the answer that needed it and checked before that answer is taken.

What the worker computes is then what the replay would: the same function,
:class:`rcmdp_lp._bnb_exact.ExactCertificates`, on the same model (pickled: the same floats). The two
processes talk through pipes in pickle frames, one item at a time, fed by a thread of the search's
process (it waits on the pipe, not on the CPU; the model is sent from that thread too, so a worker slow to
start never holds up the search). Any failure of the worker (it cannot start, dies, answers out of turn,
runs other code) ends the prefetch, is recorded in :attr:`Prefetch.failed`, and leaves the replay to do
all the work, as without it.
"""

from __future__ import annotations

import hashlib
import importlib
import os
import pickle
import subprocess
import sys
import threading
import time
import types
from collections import deque
from typing import Any

__all__ = ["ExactWorkerWarning", "Prefetch", "can_start", "cores", "spare_core", "code_digest", "loaded_digests"]

#: Item kinds: a certificate of the search, Lagrangian ``(lo, hi, lam, values)`` or McCormick ``(lo, hi, MC,
#: data)``, and a prune ``(lo, hi, constraint values)``
#: (:class:`rcmdp_lp._bnb_exact.ExactCertificates`).
BOUND, PRUNE = 0, 1

#: What the worker runs: set its path to the parent's (sent first), then serve. ``-P`` keeps the working
#: directory off its path until then.
_BOOT = ("import pickle, sys; sys.path[:] = pickle.load(sys.stdin.buffer); "
         "from rcmdp_lp._bnb_prefetch import _serve; _serve()")

_PACKAGE = __name__.split(".")[0]

#: Constants hashed by value (:func:`code_digest`); containers of them are walked.
_SCALARS = (int, float, complex, str, bytes, bool, type(None))
_SIMPLE = _SCALARS + (tuple, frozenset)


class ExactWorkerWarning(UserWarning):
    """The exact pass's second process stopped helping (it could not start, died, or runs other code); the
    result is what it would be without it."""


def can_start() -> bool:
    """There is a Python interpreter to start (not in a frozen application, whose executable is itself)."""
    return not getattr(sys, "frozen", False) and bool(sys.executable)


def spare_core() -> bool:
    """The rule of ``exact_worker=None``: this process may use two or more cores and is not itself a worker
    of the caller's ``multiprocessing`` pool."""
    import multiprocessing

    return cores() >= 2 and multiprocessing.parent_process() is None


def cores() -> int:
    """The cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def _feed_code(h: Any, code: types.CodeType) -> None:
    """Hash a code object by what it does: its bytecode, names and constants (nested code too), no line numbers."""
    h.update(code.co_qualname.encode())
    h.update(code.co_code)
    for names in (code.co_names, code.co_varnames, code.co_freevars, code.co_cellvars):
        h.update(repr(names).encode())
    h.update(repr((code.co_argcount, code.co_kwonlyargcount, code.co_posonlyargcount, code.co_flags)).encode())
    for c in code.co_consts:
        _feed_value(h, c)


def _feed_value(h: Any, x: Any) -> None:
    if isinstance(x, types.CodeType):
        _feed_code(h, x)
    elif isinstance(x, (tuple, list)):
        h.update(b"(")
        for y in x:
            _feed_value(h, y)
        h.update(b")")
    elif isinstance(x, frozenset):  # its order follows the string hash seed, which differs between processes
        h.update(repr(sorted(repr(y) for y in x)).encode())
    elif isinstance(x, _SCALARS):
        h.update(f"{type(x).__name__}:{x!r};".encode())
    elif _function_code(x) is not None:  # a function held in a constant (a numba dispatcher in a tuple)
        _feed_code(h, _function_code(x))
    else:  # any other object: its type only (its repr may hold a memory address)
        h.update(f"<{type(x).__qualname__}>;".encode())


def _function_code(x: Any) -> types.CodeType | None:
    """The code of a function, method, property getter or numba dispatcher (its Python function)."""
    x = getattr(x, "py_func", x)
    x = getattr(x, "__func__", x)
    code = getattr(x, "__code__", None)
    return code if isinstance(code, types.CodeType) else None


def code_digest(module: types.ModuleType) -> str:
    """SHA-256 of what a module runs: its file, the code of its functions and classes, its simple constants.

    Two processes that loaded the same source file of the same package get the same digest; another file,
    an edited one, or another Python version gives another (the bytecode differs). Objects defined in
    other modules are left to those modules' digests.
    """
    h = hashlib.sha256()
    h.update(f"{module.__name__}|{getattr(module, '__file__', None)}|".encode())
    for name in sorted(vars(module)):
        x = vars(module)[name]
        if isinstance(x, _SIMPLE):
            h.update(name.encode())
            _feed_value(h, x)
            continue
        code = _function_code(x)
        if code is not None and getattr(x, "__module__", None) == module.__name__:
            h.update(name.encode())
            _feed_code(h, code)
        elif isinstance(x, type) and x.__module__ == module.__name__:
            h.update(b"class " + name.encode())
            h.update(repr([b.__qualname__ for b in x.__mro__]).encode())
            for attr in sorted(vars(x)):
                y = vars(x)[attr]
                for part in ((y.fget, y.fset, y.fdel) if isinstance(y, property) else (y,)):
                    c = _function_code(part)
                    if c is not None:
                        h.update(attr.encode())
                        _feed_code(h, c)
                if isinstance(y, _SIMPLE):
                    h.update(attr.encode())
                    _feed_value(h, y)
    return h.hexdigest()


def _version(name: str) -> str:
    try:
        return str(getattr(importlib.import_module(name), "__version__", "?"))
    except ImportError:  # pragma: no cover - dependencies
        return "absent"


def _versions() -> dict[str, str]:
    return {"python": sys.version, **{n: _version(n) for n in ("numpy", "scipy", "flint", "numba")}}


def _package_sources() -> dict[str, tuple[int, int]]:
    """``{path: (mtime_ns, size)}`` of the package's source files."""
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    out = {}
    for d, _, files in os.walk(os.path.join(root, _PACKAGE)):
        for f in files:
            if f.endswith(".py"):
                path = os.path.join(d, f)
                try:
                    st = os.stat(path)
                except OSError:  # pragma: no cover - removed while walking
                    continue
                out[path] = (st.st_mtime_ns, st.st_size)
    return out


#: The package's source files as they were when this process imported it: a file changed since (an edit, a
#: checkout) may differ from the code this process runs, so a worker that loads it is refused.
_SOURCES_AT_IMPORT = _package_sources()


def _file_sha(module: types.ModuleType) -> str:
    path = getattr(module, "__file__", None)
    if not path:
        return "no file"
    try:
        with open(path, "rb") as f:
            return hashlib.sha256(f.read()).hexdigest()
    except OSError:
        return "unreadable"


def loaded_digests(names: Any = None) -> dict[str, str]:
    """``{module name: "code_digest file_sha256"}`` of the package's loaded modules (or of ``names``, imported
    if need be), plus the versions of Python and the numerical libraries under ``"versions:..."`` keys."""
    if names is None:
        names = [n for n, m in list(sys.modules.items())
                 if m is not None and (n == _PACKAGE or n.startswith(_PACKAGE + "."))]
    out = {}
    for n in names:
        if n.startswith("versions:"):
            continue
        mod = sys.modules[n] if n in sys.modules else importlib.import_module(n)
        out[n] = f"{code_digest(mod)} {_file_sha(mod)}"  # what runs, and the source it came from
    out.update({f"versions:{k}": v for k, v in _versions().items()})
    return out


def _changed_since_import(modules: Any) -> str | None:
    """The first of ``modules``' source files that is not as it was when this process imported the package."""
    for n in modules:
        mod = sys.modules.get(n)
        path = os.path.abspath(mod.__file__) if mod is not None and getattr(mod, "__file__", None) else None
        if path is None:
            continue
        try:
            st = os.stat(path)
            now = (st.st_mtime_ns, st.st_size)
        except OSError:
            now = None
        if _SOURCES_AT_IMPORT.get(path) != now:
            return path
    return None


def _digests_match(theirs: Any) -> str | None:
    """None when the worker's digests equal this process's, else what differs."""
    if not isinstance(theirs, dict) or not theirs:
        return "the worker sent no code digests"
    try:
        mine = loaded_digests([n for n in theirs if isinstance(n, str)])
    except Exception as exc:  # noqa: BLE001 - a module this process cannot load: not the same code
        return f"the worker loaded a module this process cannot import ({type(exc).__name__}: {exc})"
    for n in sorted(theirs, key=str):
        if mine.get(n) != theirs[n]:
            return f"the worker runs other code than this process ({n} differs)"
    changed = _changed_since_import([n for n in theirs if isinstance(n, str) and not n.startswith("versions:")])
    if changed is not None:
        return f"the worker runs other code than this process ({changed} changed since this process imported it)"
    return None


#: A worker silent on one item for longer than ``max(STALL_MIN_SECONDS, STALL_FACTOR x`` the median time of its
#: answers so far) is stalled (stopped, swapped out, deadlocked): :meth:`Prefetch.get` stops it and records why
#: in ``failed``, so that the caller computes everything itself and says so. Until ``STALL_WARMUP`` answers have
#: come back (the first items also import and compile in the worker), the limit is ``STALL_FIRST_SECONDS``.
STALL_MIN_SECONDS = 2.0
STALL_FACTOR = 50.0
STALL_WARMUP = 5
STALL_FIRST_SECONDS = 30.0


def _worker_path() -> list[str]:
    """The worker's ``sys.path``: the folder this package was imported from first, then this process's entries
    made absolute (a relative entry such as ``''`` is resolved against the worker's working directory, which is
    the parent's *current* one: after an ``os.chdir`` it named another folder, and the worker imported another
    copy of the package, refused by its digest)."""
    here = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    return [here] + [os.path.abspath(p) for p in sys.path]


class Prefetch:
    """A worker process re-deriving certificates exactly, fed in the order :meth:`submit` receives them.

    ``done[key]`` is the float lower bound (rounded down; ``inf``: the box holds no policy) of a bound
    item, or whether a prune is proven. ``submit`` never blocks; :meth:`close` stops the worker.
    ``failed`` says why the worker stopped helping (None while it helps); ``verified`` is True once the
    worker's code was found to be this process's.
    """

    def __init__(self, model: Any) -> None:
        self.done: dict[int, Any] = {}
        self.sent = 0
        self.failed: str | None = None
        self.verified = False
        self._todo: deque = deque()
        self._keys: set[int] = set()
        self._lock = threading.Lock()
        self._claimed: set[int] = set()  # taken back by the caller before they were sent (never sent)
        self._inflight: int | None = None  # the item the worker is computing now
        self._answered: set[int] = set()  # every key the worker has answered (done, or undecided)
        self._sent_at = 0.0  # when the item in flight was sent
        self._took: deque = deque(maxlen=256)  # seconds per answer, the latest ones (the stall limit)
        self._wake = threading.Event()
        self._closed = False
        if not can_start():
            raise RuntimeError("no Python interpreter for the worker")
        self._model = pickle.dumps(model, protocol=pickle.HIGHEST_PROTOCOL)  # sent by the feeder thread
        env = dict(os.environ, PYTHONHASHSEED="0", OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1",
                   MKL_NUM_THREADS="1", NUMBA_NUM_THREADS="1")
        # the caller's isolation flags too (-I, -E, -s: no environment variables, no user site), then -P
        flags = ["-I"] if sys.flags.isolated else (["-E"] * bool(sys.flags.ignore_environment)
                                                   + ["-s"] * bool(sys.flags.no_user_site))
        flags += ["-O"] * sys.flags.optimize  # -O changes the compiled code, hence its digest: the same flag
        self._proc = subprocess.Popen([sys.executable, *flags, "-P", "-c", _BOOT], stdin=subprocess.PIPE,
                                      stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, env=env)
        try:
            self._thread = threading.Thread(target=self._feed, name="rcmdp-exact-prefetch", daemon=True)
            self._thread.start()
        except BaseException:  # no thread: reap the worker, and let the caller go on without it
            self._proc.kill()
            self._proc.wait()
            raise

    def submit(self, key: int, kind: int, payload: tuple) -> None:
        """Queue one item (once per key)."""
        if self._closed or self.failed is not None or key in self._keys:
            return
        self._keys.add(key)
        self._todo.append((key, kind, payload))
        self._wake.set()

    def queued(self) -> int:
        """Items submitted and not yet sent to the worker."""
        return len(self._todo)

    def get(self, key: int, wait: float = 10.0) -> Any:
        """The worker's value of ``key``, or None: then the caller computes it, and the worker will not.

        A value being computed right now is waited for (at most ``wait`` seconds); one still queued is taken
        back from the worker, so that no item is computed twice. A worker silent on its item past the stall
        limit (:data:`STALL_FACTOR`) is stopped, with ``failed`` saying so.
        """
        with self._lock:
            if key in self.done:
                return self.done[key]
            if key != self._inflight or self.failed is not None or self._closed:
                self._claimed.add(key)
                return None
            stall_at = self._sent_at + self.stall_limit()
        now = time.perf_counter()
        t_end = now + wait
        while now < min(t_end, stall_at):
            with self._lock:
                if key in self._answered or self.failed is not None or self._closed:
                    return self.done.get(key)
            time.sleep(0.0005)
            now = time.perf_counter()
        with self._lock:
            if key in self._answered or self.failed is not None or self._closed:
                return self.done.get(key)
            stalled = now >= stall_at
            if stalled:
                self.failed = (f"no answer for {now - self._sent_at:.1f} s on one certificate, against a limit of "
                               f"{stall_at - self._sent_at:.1f} s: the worker stalled")
        if stalled:
            self._stop()
        return None

    def stall_limit(self) -> float:
        """Seconds the worker may stay silent on one item (:data:`STALL_FACTOR`)."""
        took = sorted(self._took)
        if len(took) < STALL_WARMUP:
            return STALL_FIRST_SECONDS
        return max(STALL_MIN_SECONDS, STALL_FACTOR * took[len(took) // 2])

    def _send(self, obj: Any, raw: bool = False) -> None:
        self._proc.stdin.write(obj if raw else pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL))
        self._proc.stdin.flush()

    def _feed(self) -> None:
        try:
            self._send(_worker_path())
            self._send(self._model, raw=True)
            self._model = b""
            why = _digests_match(pickle.load(self._proc.stdout))
            if why is not None:
                raise RuntimeError(why)
            self.verified = True
            while not self._closed:
                if not self._todo:
                    self._wake.wait(0.5)
                    self._wake.clear()
                    continue
                with self._lock:
                    key, kind, payload = self._todo.popleft()
                    if key in self._claimed:
                        continue  # the caller computes it itself
                    self._inflight = key
                    self._sent_at = time.perf_counter()
                self._send((key, kind, payload))
                self.sent += 1
                got_key, value, new_modules = pickle.load(self._proc.stdout)
                if got_key != key:
                    raise RuntimeError("the worker answered out of turn")
                if new_modules is not None:  # it loaded more of the package for this item: the same code?
                    why = _digests_match(new_modules)
                    if why is not None:
                        raise RuntimeError(why)
                with self._lock:
                    if value is not None:  # None: the worker could not decide it (the replay will)
                        self.done[key] = value
                    self._answered.add(key)
                    self._inflight = None
                    self._took.append(time.perf_counter() - self._sent_at)
        except Exception as exc:  # noqa: BLE001 - the replay does the work itself then
            if not self._closed and self.failed is None:  # a stall found by get() keeps its own reason
                self.failed = f"{type(exc).__name__}: {exc}"
                self._stop()

    def _stop(self) -> None:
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

    def close(self) -> None:
        """Stop the worker (idempotent)."""
        if self._closed:
            return
        self._closed = True
        self._wake.set()
        self._stop()
        self._thread.join(timeout=5.0)

    def __enter__(self) -> Prefetch:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def _serve() -> None:  # pragma: no cover - runs in the worker process (tested through Prefetch)
    from ._bnb_exact import ExactCertificates

    inp, out = sys.stdin.buffer, sys.stdout.buffer
    X = ExactCertificates(pickle.load(inp))
    reported = loaded_digests()
    pickle.dump(reported, out, protocol=pickle.HIGHEST_PROTOCOL)
    out.flush()
    while True:
        try:
            key, kind, payload = pickle.load(inp)
        except EOFError:
            return
        try:
            value: Any = X.prune(payload) if kind == PRUNE else X.bound(payload)
        except Exception:  # noqa: BLE001 - not decided here: the replay computes it (and sees the error)
            value = None
        new = [n for n, m in list(sys.modules.items()) if m is not None and n not in reported
               and (n == _PACKAGE or n.startswith(_PACKAGE + "."))]
        extra = None
        if new:
            extra = loaded_digests(new)
            reported.update(extra)
        pickle.dump((key, value, extra), out, protocol=pickle.HIGHEST_PROTOCOL)
        out.flush()
