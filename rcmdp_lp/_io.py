"""Model and policy files, and atomic writes (issue 3, items 4 and 6).

Model files (``rcmdp-model``, schema version 1)
-----------------------------------------------
A model is one JSON object. Every number is written with ``repr`` of the
float64 value, which Python reads back bit for bit, so
``load_model(save_model(m, p)).digest() == m.digest()``.

.. code-block:: json

    {
      "format": "rcmdp-model",
      "version": 1,
      "description": "optional free text",
      "S": 2,
      "A": 1,
      "gamma": 0.9,
      "budget": 5.0,
      "initial": [1.0, 0.0],
      "transitions": [[[0.5, 0.5]], [[0.0, 1.0]]],
      "costs": [[1.0], [0.0]],
      "constraint_costs": [[0.0], [1.0]],
      "ambiguity": {"kind": "l1", "radius": 0.25, "support_only": false},
      "digest": "<64 hex digits, optional>"
    }

Fields (all required unless marked optional):

``format``, ``version``
    The tag ``"rcmdp-model"`` and the schema version ``1``.
``S``, ``A``
    Numbers of states and actions; the arrays must agree with them.
``gamma``
    Discount factor in ``[0, 1)``.
``budget``
    The budget ``d0`` on the worst-case discounted constraint cost.
``initial``
    ``p0``, a list of ``S`` probabilities.
``transitions``
    ``pbar[s][a][s']``, shape ``(S, A, S)``; each row sums to 1 (within 1e-9).
    A sparse model (docs/sparse.md) stores
    ``{"csr": {"shape": [S*A, S], "indptr": ..., "indices": ..., "data": ...}}``
    instead: its canonical CSR arrays (row ``s*A + a``), each an inline list
    or an ``.npz`` reference (integer ``indptr``/``indices``, float
    ``data``); the CSR structure is checked in full (``indptr`` starts at 0,
    never decreases and ends at the entry count; indices in ``[0, S)``).
``costs``
    ``c[s][a]``, shape ``(S, A)`` (minimised).
``constraint_costs``
    ``d[s][a]``, shape ``(S, A)``, or a state cost ``d[s]`` of shape ``(S,)``
    (broadcast over actions; :func:`save_model` always writes ``(S, A)``).
``ambiguity``
    The output of :meth:`AmbiguitySet.to_dict`: ``kind`` (``"l1"``,
    ``"linf"`` or ``"weighted_l1"``), ``radius`` (a number or an ``(S, A)``
    array), ``support_only`` (bool) and, for ``"weighted_l1"``, ``weights``
    (positive, broadcasting to ``(S, A, S)``); for ``"scenario"`` only
    ``kernels``, shape ``(K, S, A, S)`` (docs/file_formats.md).
``description`` (optional)
    Free text, ignored when loading.
``digest`` (optional)
    :meth:`RCMDP.digest` of the content, written by :func:`save_model`. When
    present, :func:`load_model` checks it, so a file edited by hand, or a
    JSON file paired with the wrong ``.npz``, is refused. Delete the field to
    accept deliberate edits.

Any array field (including the set's arrays: ``ambiguity.radius``,
``ambiguity.weights``, ``ambiguity.kernels``; each set class names its own in
``json_array_fields``)
may instead be a reference into a NumPy ``.npz`` archive,
``{"npz": "model.0123456789ab.npz", "key": "transitions"}``, whose path is
relative to the JSON file's directory. :func:`save_model` stores arrays with
at least :data:`NPZ_THRESHOLD` entries this way (or all arrays, or none, by
its ``npz`` argument). The archive's name carries the first 12 hex digits of
the model digest, so saving again never overwrites the archive that the
previous JSON file still points to: the archive is written first, the JSON
file second, each atomically, and an interrupted save leaves the old pair
intact. The superseded archive is removed after the new JSON is in place.

Any other top-level key is an error (it catches misspelt field names).
Validation goes through the :class:`~rcmdp_lp.RCMDP` constructor; every error
is a :class:`ValueError` (a missing file a :class:`FileNotFoundError`) whose
message starts with the file's path.

Policy files
------------
An ``(S, A)`` array whose rows are on the simplex, as

* ``.json``: a list of ``S`` lists of ``A`` numbers, or an object
  ``{"policy": [[...], ...]}`` (:func:`save_policy` writes the object with
  ``"format": "rcmdp-policy"`` and ``"version": 1``);
* ``.npy``: a 2-D float array (``numpy.save``; pickles are refused);
* ``.csv``: ``S`` lines of ``A`` comma-separated numbers (lines starting with
  ``#`` are comments).

Atomic writes
-------------
:func:`atomic_write_bytes` and :func:`atomic_write_text` write to a temporary
file in the target's directory, flush and ``fsync`` it, then ``os.replace`` it
onto the target (atomic on POSIX and Windows), so a reader sees either the
old file or the complete new one, never a half-written file.

References
----------
Issue 3 (items 4 and 6); docs/conventions.md (conventions).
"""

from __future__ import annotations

import io
import json
import math
import os
import re
import secrets
import stat
import zipfile
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from ._limits import (MAX_FILE_BYTES, InputTooLarge, check_max_bytes, check_regular, json_cost_error,
                      policy_count_error, read_regular, unique_keys)
from ._model import RCMDP
from ._sets import ambiguity_from_dict
from .sets import registered
from ._validation import as_float_array, check_stochastic, normalize_rows

__all__ = [
    "MODEL_FORMAT",
    "MODEL_VERSION",
    "POLICY_FORMAT",
    "POLICY_VERSION",
    "NPZ_THRESHOLD",
    "load_model",
    "save_model",
    "load_policy",
    "save_policy",
    "atomic_write_text",
    "atomic_write_bytes",
    "example_paths",
]

MODEL_FORMAT = "rcmdp-model"
MODEL_VERSION = 1
POLICY_FORMAT = "rcmdp-policy"
POLICY_VERSION = 1
#: Arrays with at least this many entries go to the sibling ``.npz`` when ``save_model(npz=None)``.
NPZ_THRESHOLD = 10_000

_MODEL_KEYS = {
    "format", "version", "description", "S", "A", "gamma", "budget", "initial",
    "transitions", "costs", "constraint_costs", "ambiguity", "digest",
}
_REQUIRED_KEYS = ("format", "version", "S", "A", "gamma", "budget", "initial",
                  "transitions", "costs", "constraint_costs", "ambiguity")
_ARRAY_FIELDS = ("transitions", "costs", "constraint_costs", "initial")


def _amb_array_fields(kind: Any = None) -> tuple[str, ...]:
    """The ambiguity keys that may hold arrays (or npz references), derived from the registered set classes.

    ``kind`` a registered kind: that class's :meth:`AmbiguitySet.json_array_fields`;
    otherwise the union over all registered sets (the kind is checked later).
    """
    reg = registered()
    if isinstance(kind, str) and kind in reg:
        return reg[kind].json_array_fields()
    return tuple(dict.fromkeys(f for cls in reg.values() for f in cls.json_array_fields()))

PathLike = str | os.PathLike


# ---------------------------------------------------------------------------
# atomic writes
# ---------------------------------------------------------------------------
def _fsync_dir(directory: Path) -> None:
    """Make the rename durable (POSIX); silently skipped where unsupported."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def atomic_write_bytes(path: PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically.

    The bytes go to a new temporary file ``.<name>.<pid>.<random>.tmp`` in
    the same directory, which is flushed, ``fsync``-ed and then renamed onto
    ``path`` with :func:`os.replace`. If anything fails (or the process is
    interrupted) before the rename, ``path`` is untouched; on an exception
    the temporary file is removed, and the temporary files that killed
    writers left behind (their process id no longer runs) are removed by the
    next write to the same file. Errors name ``path``, never the temporary
    file; a directory as ``path`` is an :class:`IsADirectoryError`. An existing file's permission bits are
    kept; a new file gets the usual ``0o666 & ~umask``.

    Parameters
    ----------
    path : str or os.PathLike
        Target file; its directory must exist.
    data : bytes

    Returns
    -------
    pathlib.Path
        The target path.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> d = pathlib.Path(tempfile.mkdtemp())
    >>> atomic_write_bytes(d / "x.bin", b"abc").read_bytes()
    b'abc'
    """
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise ValueError(f"`data` must be bytes, got {type(data).__name__}")
    target = Path(path)
    directory = target.parent
    if target.is_dir():
        raise IsADirectoryError(21, "Is a directory (give a file name to write)", str(target))
    try:
        mode = stat.S_IMODE(os.stat(target).st_mode)
    except FileNotFoundError:
        mode = None
    _remove_stale_temps(target)
    while True:
        tmp = directory / f".{target.name}.{os.getpid()}.{secrets.token_hex(6)}.tmp"
        try:
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0), 0o666)
            break
        except FileExistsError:  # pragma: no cover - 48 random bits
            continue
        except OSError as exc:  # name the target, not the temporary file
            raise type(exc)(exc.errno, exc.strerror, str(target)) from None
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        if mode is not None:
            os.chmod(tmp, mode)
        os.replace(tmp, target)
    except BaseException as exc:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        if isinstance(exc, OSError) and exc.filename is not None and str(exc.filename) == str(tmp):
            raise type(exc)(exc.errno, exc.strerror, str(target)) from None  # name the destination
        raise
    _fsync_dir(directory)
    return target


_TEMP_RE = re.compile(r"\.(?P<name>.+)\.(?P<pid>\d+)\.[0-9a-f]{12}\.tmp")


def _pid_alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OSError):
        return True
    return True


def _remove_stale_temps(target: Path) -> None:
    """Remove temporary files of earlier writes to ``target`` whose writer process is gone (kill -9, power loss).

    Temporary files are named ``.<name>.<pid>.<12 hex>.tmp``; a file whose
    process no longer runs can never be renamed into place. Best effort.
    """
    try:
        entries = os.listdir(target.parent or ".")
    except OSError:
        return
    prefix = f".{target.name}."
    for e in entries:
        if not e.startswith(prefix):
            continue
        m = _TEMP_RE.fullmatch(e)
        if m is None or m.group("name") != target.name or _pid_alive(int(m.group("pid"))):
            continue
        try:
            os.unlink(target.parent / e)
        except OSError:
            pass


def atomic_write_text(path: PathLike, text: str, *, encoding: str = "utf-8") -> Path:
    """Write ``text`` to ``path`` atomically (see :func:`atomic_write_bytes`).

    Examples
    --------
    >>> import tempfile, pathlib
    >>> d = pathlib.Path(tempfile.mkdtemp())
    >>> atomic_write_text(d / "x.txt", "hello\\n").read_text()
    'hello\\n'
    """
    if not isinstance(text, str):
        raise ValueError(f"`text` must be a str, got {type(text).__name__}")
    return atomic_write_bytes(path, text.encode(encoding))


# ---------------------------------------------------------------------------
# helpers
# ---------------------------------------------------------------------------
def read_text(path: Path, max_bytes: int | None = None) -> str:
    """UTF-8 text of a regular file of at most ``max_bytes``; errors name the file."""
    raw = read_regular(path, max_bytes)  # FileNotFoundError etc. propagate (OSError names the file)
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise ValueError(f"{path}: not a UTF-8 text file ({exc.reason} at byte {exc.start})") from None


def parse_json(text: str, path: Path | str, *, counted: bool = False) -> Any:
    """``json.loads`` whose every failure is a ``ValueError`` naming ``path``.

    The text is refused before it is parsed when parsing would cost more memory than such a file can
    need (:func:`rcmdp_lp._limits.json_cost_error`: a file of empty arrays costs 30-50 bytes per byte),
    unless the caller has ``counted`` it exactly against its model.
    """
    if not counted and (why := json_cost_error(text)):
        raise InputTooLarge(f"{path}: refused before parsing: {why}")
    try:
        return json.loads(text, object_pairs_hook=unique_keys)
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: malformed JSON: {exc.msg} at line {exc.lineno} column {exc.colno}") from None
    except RecursionError:
        raise ValueError(f"{path}: malformed JSON: nested too deeply") from None
    except ValueError as exc:  # e.g. an integer literal longer than Python's 4300-digit conversion limit
        raise ValueError(f"{path}: malformed JSON: {str(exc).split(';')[0]}") from None


def _read_json(path: Path, max_bytes: int | None = None) -> Any:
    return parse_json(read_text(path, max_bytes), path)


def _json_numbers(node: Any, field: str, path: Path) -> None:
    """Refuse strings, booleans, nulls and objects inside a numeric JSON array (numpy would convert them)."""
    stack = [(node, "")]
    while stack:
        n, where = stack.pop()
        if isinstance(n, list):
            stack.extend((x, f"{where}[{i}]") for i, x in enumerate(n))
        elif isinstance(n, bool) or not isinstance(n, (int, float)):
            raise ValueError(f"{path}: `{field}{where}` must be a number, got {json.dumps(n)[:40]}")
        elif isinstance(n, int) and abs(n).bit_length() > 1000:
            raise ValueError(f"{path}: `{field}{where}` is an integer too large for a float64 "
                             f"({len(str(abs(n)))} digits)")


def _fmt(v: Any, indent: int) -> str:
    """Readable JSON: one key per line, nested arrays broken so that each innermost row is one line."""
    pad = " " * (indent + 2)
    if isinstance(v, list) and v and isinstance(v[0], list):
        return "[\n" + ",\n".join(pad + _fmt(x, indent + 2) for x in v) + "\n" + " " * indent + "]"
    if isinstance(v, dict) and any(isinstance(x, (list, dict)) for x in v.values()):
        items = [pad + json.dumps(k) + ": " + _fmt(x, indent + 2) for k, x in v.items()]
        return "{\n" + ",\n".join(items) + "\n" + " " * indent + "}"
    # allow_nan=False: a model never holds NaN/inf, and strict JSON has no spelling for them.
    return json.dumps(v, allow_nan=False)


def _dumps(obj: Any) -> str:
    return _fmt(obj, 0) + "\n"


def _is_ref(x: Any) -> bool:
    return isinstance(x, dict) and "npz" in x


class _NpzCache:
    """Open each referenced archive once while loading one model.

    Safety (issue 9, sections 3 and 4): a reference must be a relative path
    that resolves, after symlinks, inside the model file's folder; anything
    else is refused with one message before the path is opened, so the
    error does not tell whether some outside file exists. Only regular
    files are opened. Each member's ``.npy`` header (shape, dtype) is read
    and checked against the field's expected size before any data is
    decompressed, so a small archive that inflates to gigabytes is refused
    at its header.
    """

    def __init__(self, json_path: Path, max_entries: int, max_bytes: int = MAX_FILE_BYTES) -> None:
        self.json_path = json_path
        self.base = json_path.parent
        self.max_entries = max_entries
        self.max_bytes = max_bytes
        self.left = max_bytes  # bytes the model's arrays may still inflate to, in all
        self.archives: dict[str, zipfile.ZipFile] = {}

    def _target(self, name: str, field: str) -> Path:
        refused = ValueError(f"{self.json_path}: `{field}`: the npz reference {name[:80]!r} must be a relative path "
                             f"to a file inside the model file's folder ({self.base.resolve()})")
        parts = re.split(r"[\\/]", name)
        if (not name or "\x00" in name or os.path.isabs(name) or name[:1] in "/\\" or re.match(r"^[A-Za-z]:", name)
                or any(p in ("", ".", "..") for p in parts)):
            raise refused
        base_real = os.path.realpath(self.base)
        target = os.path.realpath(os.path.join(base_real, name))
        if os.path.commonpath([base_real, target]) != base_real or target == base_real:
            raise refused
        return Path(target)

    def _archive(self, name: str, field: str) -> zipfile.ZipFile:
        if name in self.archives:
            return self.archives[name]
        target = self._target(name, field)
        try:
            fd = os.open(target, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_BINARY", 0))
        except FileNotFoundError:
            raise FileNotFoundError(2, f"referenced by {self.json_path} (`{field}`): No such file",
                                    str(self.base / name)) from None
        fh = os.fdopen(fd, "rb")
        try:
            check_regular(self.base / name, fd)
            arc = zipfile.ZipFile(fh)
        except (zipfile.BadZipFile, ValueError, OSError, EOFError) as exc:
            fh.close()
            why = "not a zip archive" if isinstance(exc, zipfile.BadZipFile) else str(exc)
            raise ValueError(f"{self.base / name}: not a readable .npz archive ({why}); referenced by `{field}` "
                             f"in {self.json_path}") from None
        self.archives[name] = arc
        return arc

    def resolve(self, ref: dict[str, Any], field: str, max_entries: int | None = None) -> np.ndarray:
        where = f"{self.json_path}: `{field}`"
        if set(ref) != {"npz", "key"} or not isinstance(ref["npz"], str) or not isinstance(ref["key"], str):
            raise ValueError(f'{where} must be an array or {{"npz": "<file>.npz", "key": "<name>"}}, got {ref!r:.200}')
        name, key = ref["npz"], ref["key"]
        arc = self._archive(name, field)
        shown = self.base / name
        members = {n[:-4]: n for n in arc.namelist() if n.endswith(".npy")}
        if key not in members:
            raise ValueError(f"{shown}: no array {key[:80]!r} (referenced by `{field}` in {self.json_path}); "
                             f"it holds {sorted(members)[:20]}")
        info = arc.getinfo(members[key])
        try:
            with arc.open(info) as fh:
                arr = _read_npy(fh, self.max_entries if max_entries is None else max_entries, info.file_size,
                                self.left, self.max_bytes)
            self.left -= arr.nbytes
            return arr
        except InputTooLarge as exc:
            raise InputTooLarge(f"{shown}: array {key[:80]!r} (`{field}` in {self.json_path}): {exc}") from None
        except (zipfile.BadZipFile, OSError, EOFError, ValueError) as exc:
            raise ValueError(f"{shown}: array {key[:80]!r} is not a readable numeric array ({exc}); "
                             f"referenced by `{field}` in {self.json_path}") from None

    def close(self) -> None:
        for arc in self.archives.values():
            fp = arc.fp
            arc.close()
            if fp is not None:
                fp.close()


#: Most entries one ``.npz`` member may declare (8 GiB of float64), whatever S and A say.
MAX_NPZ_ENTRIES = 2**30


def model_array_bytes(S: int, A: int) -> int:
    """Default bound on the bytes a model's ``.npz`` arrays may inflate to in all (:func:`load_model`).

    Room for what a model of this size holds, twice: dense transitions ``(S, A, S)``, the costs, the
    initial distribution and a set's radii, and one more ``(S, A, S)`` array (a weighted ball's weights,
    a second scenario kernel), in float64; at least :data:`rcmdp_lp._limits.MAX_FILE_BYTES` (256 MiB).
    A scenario set with more kernels of a large model needs ``max_bytes``.
    """
    return max(MAX_FILE_BYTES, 2 * 8 * (2 * S * A * S + 4 * S * A + S))


#: Largest S or A a model file may declare (dense arrays of that size could not be stored anyway).
MAX_DIM = 10**7


def _check_int(doc: dict[str, Any], key: str, path: Path) -> int:
    v = doc[key]
    if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= MAX_DIM:
        shown = f"an integer of {len(str(abs(v)))} digits" if isinstance(v, int) and abs(v) > MAX_DIM else f"{v!r:.60}"
        raise ValueError(f"{path}: `{key}` must be an integer from 1 to {MAX_DIM:,}, got {shown}")
    return v


def _check_number(doc: dict[str, Any], key: str, path: Path) -> float:
    v = doc[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ValueError(f"{path}: `{key}` must be a number, got {v!r:.60}")
    if isinstance(v, int) and abs(v).bit_length() > 1000:
        raise ValueError(f"{path}: `{key}` is an integer too large for a float64 ({len(str(abs(v)))} digits)")
    return v


def _expect_shape(arr: Any, field: str, shapes: tuple[tuple[int, ...], ...], path: Path) -> None:
    try:
        a = np.asarray(arr, dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        raise ValueError(f"{path}: `{field}` must be a numeric array "
                         f"(nested lists of equal length), expected shape {_shape_str(shapes)}") from None
    if a.shape not in shapes:
        raise ValueError(f"{path}: `{field}` has shape {a.shape}, expected {_shape_str(shapes)}")


def _shape_str(shapes: tuple[tuple[int, ...], ...]) -> str:
    return " or ".join(str(s) for s in shapes)


# ---------------------------------------------------------------------------
# models
# ---------------------------------------------------------------------------
def load_model(path: PathLike, *, max_bytes: int | None = None) -> RCMDP:
    """Read an RCMDP from a JSON model file (format in the module docstring).

    Parameters
    ----------
    path : str or os.PathLike
        The JSON file; ``.npz`` references are relative paths inside its
        directory (absolute paths, ``..`` and symlinks that lead outside it
        are refused).
    max_bytes : int, optional
        Most bytes read from the JSON file (default
        :data:`rcmdp_lp._limits.MAX_FILE_BYTES`, 256 MiB), and most bytes the
        arrays of its ``.npz`` sibling may inflate to in all (default
        :func:`model_array_bytes`: twice what a dense model of this ``S`` and
        ``A`` holds, at least 256 MiB). Each array is also bounded by the
        shape that ``S`` and ``A`` allow; both are checked at its header,
        before it is decompressed.

    Returns
    -------
    RCMDP
        Validated by the constructor; bit-identical to the model that
        :func:`save_model` wrote.

    Raises
    ------
    FileNotFoundError
        The file (or a referenced ``.npz``) does not exist.
    ValueError
        Malformed JSON, a missing or unknown field, a wrong shape, rows not
        summing to 1, a non-finite number, a digest mismatch, ... The message
        starts with the file's path and names the field.

    References
    ----------
    Issue 3, item 4.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> from rcmdp_lp import RCMDP, L1Ball, load_model, save_model
    >>> m = RCMDP(transitions=[[[0.5, 0.5]], [[0.0, 1.0]]], costs=[[1.0], [0.0]],
    ...           constraint_costs=[0.0, 1.0], budget=5.0, gamma=0.9,
    ...           initial=[1.0, 0.0], ambiguity=L1Ball(0.25))
    >>> p = save_model(m, pathlib.Path(tempfile.mkdtemp()) / "m.json")
    >>> load_model(p).digest() == m.digest()
    True
    """
    path = Path(path)
    doc = _read_json(path, max_bytes)
    if not isinstance(doc, dict):
        raise ValueError(f"{path}: expected a JSON object with \"format\": \"{MODEL_FORMAT}\", got a {type(doc).__name__}")
    if doc.get("format") != MODEL_FORMAT:
        raise ValueError(f"{path}: `format` must be {MODEL_FORMAT!r}, got {doc.get('format')!r} (is this a model file?)")
    if type(doc.get("version")) is not int or doc.get("version") != MODEL_VERSION:  # not true, not 1.0
        raise ValueError(f"{path}: unsupported `version` {doc.get('version')!r}, this rcmdp reads version {MODEL_VERSION}")
    missing = [k for k in _REQUIRED_KEYS if k not in doc]
    if missing:
        raise ValueError(f"{path}: missing field(s) {', '.join(repr(k) for k in missing)}")
    unknown = sorted(set(doc) - _MODEL_KEYS)
    if unknown:
        raise ValueError(f"{path}: unknown field(s) {', '.join(repr(k) for k in unknown)}; "
                         f"allowed: {', '.join(sorted(_MODEL_KEYS))}")
    S = _check_int(doc, "S", path)
    A = _check_int(doc, "A", path)
    gamma = _check_number(doc, "gamma", path)
    budget = _check_number(doc, "budget", path)
    amb_doc = doc["ambiguity"]
    if not isinstance(amb_doc, dict):
        raise ValueError(f"{path}: `ambiguity` must be an object like "
                         f'{{"kind": "l1", "radius": 0.1, "support_only": false}}, got {amb_doc!r}')
    cache = _NpzCache(path, max_entries=min(S * A * S, MAX_NPZ_ENTRIES),
                      max_bytes=model_array_bytes(S, A) if max_bytes is None else check_max_bytes(max_bytes))
    try:
        arrays: dict[str, Any] = {}
        for key in _ARRAY_FIELDS:
            v = doc[key]
            if key == "transitions" and isinstance(v, dict) and "csr" in v:
                arrays[key] = _load_csr(v, cache, S, A, path)
            elif _is_ref(v):
                arrays[key] = cache.resolve(v, key)
            else:
                _json_numbers(v, key, path)
                arrays[key] = v
        amb_doc = dict(amb_doc)
        for key in _amb_array_fields(amb_doc.get("kind")):
            if _is_ref(amb_doc.get(key)):
                # an ambiguity array may be larger than one (S, A, S) array (ScenarioSet: K kernels)
                amb_doc[key] = cache.resolve(amb_doc[key], f"ambiguity.{key}", MAX_NPZ_ENTRIES)
            elif key in amb_doc:
                _json_numbers(amb_doc[key], f"ambiguity.{key}", path)
        if "support_only" in amb_doc and not isinstance(amb_doc["support_only"], bool):
            raise ValueError(f"{path}: `ambiguity.support_only` must be true or false, "
                             f"got {json.dumps(amb_doc['support_only'])[:40]}")
    finally:
        cache.close()
    if not _is_sparse(arrays["transitions"]):
        _expect_shape(arrays["transitions"], "transitions", ((S, A, S),), path)
    _expect_shape(arrays["costs"], "costs", ((S, A),), path)
    _expect_shape(arrays["constraint_costs"], "constraint_costs", ((S, A), (S,)), path)
    _expect_shape(arrays["initial"], "initial", ((S,),), path)
    try:
        amb = ambiguity_from_dict(amb_doc)
        model = RCMDP(ambiguity=amb, budget=budget, gamma=gamma, **arrays)
    except ValueError as exc:
        msg = str(exc)
        if msg.startswith(tuple(f"`{k}" for k in (*_amb_array_fields(), "support_only"))):
            msg = "`ambiguity." + msg[1:]
        raise ValueError(f"{path}: {msg}") from None
    stored = doc.get("digest")
    if stored is not None:
        if not isinstance(stored, str) or not re.fullmatch(r"[0-9a-f]{64}", stored):
            raise ValueError(f"{path}: `digest` must be 64 lowercase hex digits, got {stored!r}")
        if stored != model.digest():
            raise ValueError(f"{path}: `digest` does not match the content (the file was edited, or its .npz "
                             f"belongs to another save); delete the \"digest\" field to accept the content as it is")
    return model


def _is_sparse(x: Any) -> bool:
    return type(x).__module__.startswith("scipy.sparse")


def _load_csr(v: dict[str, Any], cache: "_NpzCache", S: int, A: int, path: Path) -> Any:
    """The ``{"csr": {...}}`` form of ``transitions``: strict keys, bounded sizes, full CSR structure check."""
    from scipy import sparse

    if set(v) != {"csr"} or not isinstance(v["csr"], dict):
        raise ValueError(f'{path}: `transitions` as sparse must be {{"csr": {{"shape": [S*A, S], "indptr": ..., '
                         f'"indices": ..., "data": ...}}}}, got keys {sorted(v)[:10]}')
    c = v["csr"]
    if set(c) != {"shape", "indptr", "indices", "data"}:
        raise ValueError(f"{path}: `transitions.csr` must have exactly the keys data, indices, indptr, shape; "
                         f"got {sorted(c)[:10]}")
    if c["shape"] != [S * A, S]:
        raise ValueError(f"{path}: `transitions.csr.shape` must be [{S * A}, {S}] (S*A, S), got {c['shape']!r:.80}")
    most = min(S * A * S, MAX_NPZ_ENTRIES)
    arrs: dict[str, np.ndarray] = {}
    for key, limit, kinds in (("indptr", S * A + 1, "iu"), ("indices", most, "iu"), ("data", most, "fiu")):
        x = c[key]
        field = f"transitions.csr.{key}"
        if _is_ref(x):
            a = cache.resolve(x, field, limit)
        else:
            _json_numbers(x, field, path)
            a = np.asarray(x)
            if a.size > limit:
                raise ValueError(f"{path}: `{field}` has {a.size:,} entries, more than the {limit:,} it can have")
            if a.size == 0 and key != "indptr":
                a = a.astype(np.int64 if key == "indices" else np.float64)
        if a.ndim != 1 or a.dtype.kind not in kinds:
            raise ValueError(f"{path}: `{field}` must be a 1-D array of "
                             f"{'integers' if kinds == 'iu' else 'numbers'}, got shape {a.shape}, dtype {a.dtype}")
        arrs[key] = a
    ptr, idx, dat = arrs["indptr"], arrs["indices"], arrs["data"]
    nnz = idx.shape[0]
    problem = None
    if ptr.shape[0] != S * A + 1:
        problem = f"`indptr` has {ptr.shape[0]} entries, expected S*A + 1 = {S * A + 1}"
    elif dat.shape[0] != nnz:
        problem = f"`data` has {dat.shape[0]} entries and `indices` {nnz}"
    elif ptr[0] != 0 or ptr[-1] != nnz or np.any(np.diff(ptr) < 0):
        problem = f"`indptr` must start at 0, never decrease and end at the entry count {nnz}"
    elif nnz and (idx.min() < 0 or idx.max() >= S):
        problem = f"`indices` must lie in [0, {S})"
    if problem:
        raise ValueError(f"{path}: `transitions.csr`: {problem}")
    it = np.int32 if S * A < 2**31 - 1 and nnz < 2**31 - 1 else np.int64
    return sparse.csr_array((dat.astype(np.float64), idx.astype(it), ptr.astype(it)), shape=(S * A, S))


def _model_document(model: RCMDP, npz: bool | None, npz_name: str, description: str | None
                    ) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    amb = model.ambiguity.to_dict()
    keys = _ARRAY_FIELDS[1:] if model.is_sparse else _ARRAY_FIELDS
    fields: list[tuple[str, np.ndarray]] = [(k, getattr(model, k)) for k in keys]
    if model.is_sparse:
        P = model.transitions
        fields += [("transitions.indptr", P.indptr), ("transitions.indices", P.indices), ("transitions.data", P.data)]
    amb_fields = type(model.ambiguity).json_array_fields()
    fields += [(f"ambiguity.{k}", getattr(model.ambiguity, k)) for k in amb_fields if k in amb]
    stored: dict[str, np.ndarray] = {}
    refs: dict[str, Any] = {}
    for key, arr in fields:
        arr = np.asarray(arr)
        to_npz = (arr.ndim >= 1) if npz else (npz is None and arr.size >= NPZ_THRESHOLD)
        if to_npz:
            stored[key] = np.ascontiguousarray(arr, dtype="<i8" if arr.dtype.kind in "iu" else "<f8")
            refs[key] = {"npz": npz_name, "key": key}
        else:
            refs[key] = arr.tolist()
    for k in amb_fields:
        if k in amb:
            amb[k] = refs[f"ambiguity.{k}"]
    if model.is_sparse:
        refs["transitions"] = {"csr": {"shape": [int(n) for n in model.transitions.shape],
                                       **{k: refs[f"transitions.{k}"] for k in ("indptr", "indices", "data")}}}
    doc: dict[str, Any] = {"format": MODEL_FORMAT, "version": MODEL_VERSION}
    if description is not None:
        doc["description"] = description
    doc.update({
        "S": model.S, "A": model.A, "gamma": model.gamma, "budget": model.budget,
        "initial": refs["initial"], "transitions": refs["transitions"], "costs": refs["costs"],
        "constraint_costs": refs["constraint_costs"], "ambiguity": amb, "digest": model.digest(),
    })
    return doc, stored


def _previous_npz(path: Path) -> set[str]:
    """Archive names referenced by the JSON currently at ``path`` (best effort; a bounded read)."""
    try:
        doc = json.loads(read_regular(path).decode("utf-8-sig"))
    except (OSError, ValueError, RecursionError):
        return set()
    if not isinstance(doc, dict):
        return set()
    vals = [doc.get(k) for k in _ARRAY_FIELDS]
    tr = doc.get("transitions")
    if isinstance(tr, dict) and isinstance(tr.get("csr"), dict):
        vals += list(tr["csr"].values())
    if isinstance(doc.get("ambiguity"), dict):
        vals += [doc["ambiguity"].get(k) for k in _amb_array_fields()]
    return {v["npz"] for v in vals if _is_ref(v) and isinstance(v.get("npz"), str)}


def save_model(model: RCMDP, path: PathLike, *, npz: bool | None = None, description: str | None = None) -> Path:
    """Write ``model`` to a JSON model file, atomically (format in the module docstring).

    Parameters
    ----------
    model : RCMDP
    path : str or os.PathLike
        The JSON file to write (conventionally ``*.json``).
    npz : bool or None, default None
        ``None``: arrays with at least :data:`NPZ_THRESHOLD` entries go to a
        sibling archive ``<stem>.<digest12>.npz``; ``True``: every array does;
        ``False``: everything is inline JSON.
    description : str, optional
        Free text stored in the file.

    Returns
    -------
    pathlib.Path
        ``path``.

    Notes
    -----
    Floats are written with ``repr`` (shortest round-trip form), so the round
    trip is exact: the loaded model has the same :meth:`RCMDP.digest`. The
    archive (if any) is written before the JSON file, each atomically; an
    archive named by the previous JSON at ``path`` and no longer used is
    deleted afterwards.

    Examples
    --------
    >>> import tempfile, pathlib, json
    >>> from rcmdp_lp import RCMDP, save_model
    >>> m = RCMDP(transitions=[[[1.0]]], costs=[[1.0]], constraint_costs=[0.0],
    ...           budget=0.0, gamma=0.5, initial=[1.0])
    >>> p = save_model(m, pathlib.Path(tempfile.mkdtemp()) / "m.json", npz=True)
    >>> json.loads(p.read_text())["transitions"]["key"]
    'transitions'
    """
    if not isinstance(model, RCMDP):
        raise ValueError(f"`model` must be an RCMDP, got {type(model).__name__}")
    if npz is not None and not isinstance(npz, bool):
        raise ValueError(f"`npz` must be True, False or None, got {npz!r}")
    if description is not None and not isinstance(description, str):
        raise ValueError(f"`description` must be a str or None, got {type(description).__name__}")
    path = Path(path)
    npz_name = f"{path.stem}.{model.digest()[:12]}.npz"
    doc, stored = _model_document(model, npz, npz_name, description)
    old = _previous_npz(path)
    if stored:
        buf = io.BytesIO()
        np.savez(buf, **stored)
        atomic_write_bytes(path.parent / npz_name, buf.getvalue())
    atomic_write_text(path, _dumps(doc))
    pattern = re.compile(re.escape(path.stem) + r"\.[0-9a-f]{12}\.npz")
    for name in old:
        if name != (npz_name if stored else None) and pattern.fullmatch(name):
            try:
                (path.parent / name).unlink()
            except OSError:
                pass
    return path


def _read_npy(fh: Any, most: int, size: int, left: int | None = None, total: int | None = None) -> np.ndarray:
    """One ``.npy`` array from a binary stream of ``size`` bytes, its header checked before any data is read.

    Plain numeric dtypes only (pickles refused), at most ``most`` entries, at
    most ``left`` bytes of data (what is left of the ``total`` that all the
    model's arrays may inflate to), and a stream no larger than the shape
    needs (an archive member that inflates beyond it is refused); a header
    that declares more data than the stream holds is "truncated data", found
    without allocating the declared size. The data is read once into the
    array's own buffer (no second copy).
    """
    version = np.lib.format.read_magic(fh)
    if version == (1, 0):
        shape, fortran, dtype = np.lib.format.read_array_header_1_0(fh)
    elif version == (2, 0):
        shape, fortran, dtype = np.lib.format.read_array_header_2_0(fh)
    else:
        raise ValueError(f"unsupported .npy format version {version}")
    if dtype.hasobject or dtype.kind not in "fiub":
        raise ValueError(f"dtype {dtype}, expected plain numbers (pickles are refused)")
    count = math.prod(shape)
    nbytes = count * dtype.itemsize
    if nbytes > size:
        raise ValueError(f"truncated data: its header declares shape {shape} ({nbytes:,} bytes), it holds {size:,}")
    if count > most:
        raise ValueError(f"its header declares shape {shape} ({count:,} entries), more than the {most:,} "
                         "this field can have")
    if size > nbytes + 65536:
        raise ValueError(f"it inflates to {size:,} bytes, more than its shape {shape} needs")
    if left is not None and nbytes > left:
        raise InputTooLarge(f"its header declares {nbytes:,} bytes of data, more than the {max(left, 0):,} left of "
                            f"the {total:,} bytes the model's .npz arrays may inflate to in all (raise it with "
                            f"load_model(path, max_bytes=...) if the file is trusted)")
    buf = bytearray(nbytes)
    view, got = memoryview(buf), 0
    while got < nbytes:
        n = fh.readinto(view[got:])
        if not n:
            raise ValueError("truncated data")
        got += n
    arr = np.frombuffer(buf, dtype=dtype)  # writeable: it owns the bytearray
    if fortran:  # C order, as before (a copy only for the rare Fortran-order member)
        return np.ascontiguousarray(arr.reshape(shape, order="F"))
    return arr.reshape(shape)


# ---------------------------------------------------------------------------
# policies
# ---------------------------------------------------------------------------
def load_policy(path: PathLike, model: RCMDP | None = None, *, max_bytes: int | None = None) -> np.ndarray:
    """Read an ``(S, A)`` policy from ``.json``, ``.npy`` or ``.csv``.

    Parameters
    ----------
    path : str or os.PathLike
        The file; the format follows the extension (module docstring).
    model : RCMDP, optional
        If given, the shape must be ``(model.S, model.A)``.
    max_bytes : int, optional
        Most bytes read from the file (default 256 MiB), whatever its format; a ``.npy``
        header is checked against the file's size and ``(model.S, model.A)`` before
        any array is built.

    Returns
    -------
    ndarray, shape (S, A)
        Float64, finite, every row non-negative and summing to 1 within 1e-9;
        rows off 1 by more than rounding are divided by their sum (the
        distribution the agent executes), as the model does for its rows.

    Raises
    ------
    FileNotFoundError
        The file does not exist.
    ValueError
        Unsupported extension, malformed content, not 2-D, a shape other than
        the model's ``(S, A)``, a non-finite entry, a negative entry or a row
        not summing to 1. The message starts with the file's path.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> from rcmdp_lp import load_policy, save_policy
    >>> p = save_policy([[0.25, 0.75], [1.0, 0.0]], pathlib.Path(tempfile.mkdtemp()) / "pi.csv")
    >>> load_policy(p).tolist()
    [[0.25, 0.75], [1.0, 0.0]]
    """
    if model is not None and not isinstance(model, RCMDP):
        raise ValueError(f"`model` must be an RCMDP or None, got {type(model).__name__}")
    path = Path(path)
    ext = path.suffix.lower()
    if ext == ".json":
        text = read_text(path, max_bytes)
        if model is not None and (why := policy_count_error(text, model.S, model.A)):  # before parsing
            raise InputTooLarge(f"{path}: refused before parsing: {why}")
        doc = parse_json(text, path, counted=model is not None)
        if isinstance(doc, dict):
            if "policy" not in doc:
                raise ValueError(f"{path}: expected a list of S lists of A numbers or an object with a "
                                 f"\"policy\" field, got an object with fields {sorted(doc)}")
            if "format" in doc and doc["format"] != POLICY_FORMAT:
                raise ValueError(f"{path}: `format` must be {POLICY_FORMAT!r}, got {doc['format']!r}")
            if "version" in doc and (type(doc["version"]) is not int or doc["version"] != POLICY_VERSION):
                raise ValueError(f"{path}: unsupported `version` {doc['version']!r}, this rcmdp reads version {POLICY_VERSION}")
            extra = sorted(set(doc) - {"format", "version", "policy", "description"})
            if extra:
                raise ValueError(f"{path}: unknown field(s) {extra[:10]} in a policy file; expected \"policy\" and "
                                 "optionally \"format\", \"version\", \"description\"")
            doc = doc["policy"]
        _json_numbers(doc, "policy", path)
        raw: Any = doc
    elif ext == ".npy":
        data = read_regular(path, max_bytes)  # regular files only (a FIFO never blocks), bounded
        try:  # a header declaring more data than the file holds is refused before any allocation
            raw = _read_npy(io.BytesIO(data), len(data), len(data))
        except (ValueError, EOFError, OSError) as exc:
            raise ValueError(f"{path}: not a readable .npy array ({exc})") from None
        if not isinstance(raw, np.ndarray) or raw.dtype.kind not in "fiub":
            raise ValueError(f"{path}: expected a numeric array, got dtype {getattr(raw, 'dtype', type(raw).__name__)}")
    elif ext == ".csv":
        text = read_text(path, max_bytes)
        rows = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
        cells = [[c.strip() for c in ln.split(",")] for ln in rows]
        widths = {len(r) for r in cells}
        if len(widths) > 1:
            i = next(i for i, r in enumerate(cells) if len(r) != len(cells[0]))
            raise ValueError(f"{path}: row {i} has {len(cells[i])} entries, row 0 has {len(cells[0])}; "
                             f"expected S rows of A comma-separated numbers")
        try:
            raw = [[_csv_float(c) for c in r] for r in cells]
        except ValueError as exc:
            raise ValueError(f"{path}: not a number: {str(exc).split(': ', 1)[-1]}") from None
        if not raw:
            raise ValueError(f"{path}: empty policy file, expected S rows of A comma-separated numbers")
    else:
        raise ValueError(f"{path}: unsupported policy file extension {path.suffix or '(none)'!r}, "
                         f"expected .json, .npy or .csv")
    try:
        arr = np.asarray(raw, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{path}: the policy must be a list of S lists of A numbers, all rows of equal length") from None
    if arr.ndim != 2 or 0 in arr.shape:
        raise ValueError(f"{path}: the policy must be a 2-D (S, A) array, got shape {arr.shape}")
    if model is not None and arr.shape != (model.S, model.A):
        raise ValueError(f"{path}: policy has shape {arr.shape}, expected (S, A) = ({model.S}, {model.A}) for the model")
    try:
        arr = as_float_array(arr, "policy")
        check_stochastic(arr, "policy")
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None
    return normalize_rows(np.array(arr, dtype=np.float64))


def _csv_float(c: str) -> float:
    """One CSV cell as a float: a decimal number (or nan/inf, refused later as not finite); no '1_0'."""
    if len(c) > 400 or not re.fullmatch(r"[+-]?((\d+\.?\d*|\.\d+)([eE][+-]?\d+)?|nan|inf|infinity)", c, re.I):
        raise ValueError(f"could not convert string to float: {c[:40]!r}")
    return float(c)


def save_policy(policy: Any, path: PathLike) -> Path:
    """Write an ``(S, A)`` policy atomically; the format follows the extension.

    ``.json`` writes ``{"format": "rcmdp-policy", "version": 1, "policy": [[...]]}``;
    ``.csv`` writes one row per state with ``repr`` floats; ``.npy`` uses
    :func:`numpy.save`. All three round-trip exactly.

    Parameters
    ----------
    policy : array_like, shape (S, A)
        Finite, rows on the simplex (within 1e-9).
    path : str or os.PathLike

    Returns
    -------
    pathlib.Path
        ``path``.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> from rcmdp_lp import save_policy
    >>> p = save_policy([[0.5, 0.5]], pathlib.Path(tempfile.mkdtemp()) / "pi.json")
    >>> import json
    >>> json.loads(p.read_text())
    {'format': 'rcmdp-policy', 'version': 1, 'policy': [[0.5, 0.5]]}
    """
    pi = as_float_array(policy, "policy", ndim=2)
    if 0 in pi.shape:
        raise ValueError(f"`policy` must have shape (S, A) with S, A >= 1, got shape {pi.shape}")
    check_stochastic(pi, "policy")
    path = Path(path)
    ext = path.suffix.lower()
    if ext == ".json":
        atomic_write_text(path, _dumps({"format": POLICY_FORMAT, "version": POLICY_VERSION, "policy": pi.tolist()}))
    elif ext == ".csv":
        atomic_write_text(path, "".join(",".join(repr(float(x)) for x in row) + "\n" for row in pi))
    elif ext == ".npy":
        buf = io.BytesIO()
        np.save(buf, np.ascontiguousarray(pi, dtype="<f8"), allow_pickle=False)
        atomic_write_bytes(path, buf.getvalue())
    else:
        check_policy_path(path)
    return path


#: The policy file formats, by extension (:func:`load_policy`, :func:`save_policy`).
POLICY_SUFFIXES = (".json", ".npy", ".csv")


def check_policy_path(path: PathLike, name: str = "path") -> None:
    """``ValueError`` unless ``path`` ends in a policy format's extension (callers check before long work)."""
    path = Path(path)
    if path.suffix.lower() not in POLICY_SUFFIXES:
        raise ValueError(f"`{name}` must end in .json, .npy or .csv, got {path.suffix or '(none)'!r} ({path})")


def model_inputs(path: Any, flag: str = "MODEL") -> dict[str, Any]:
    """``{flag: path}`` and the ``.npz`` archives the model file at ``path`` references (for
    :func:`check_output_paths`): writing over a model's sibling archive destroys the model as surely as
    writing over its JSON. Best effort: an unreadable file contributes itself only (loading it reports why)."""
    out: dict[str, Any] = {flag: path}
    if path is not None and Path(path).suffix.lower() == ".json":
        for name in sorted(_previous_npz(Path(path))):
            if "/" not in name and "\\" not in name:
                out[f"{flag}'s .npz archive {name}"] = Path(path).parent / name
    return out


def check_output_paths(outputs: dict[str, Any], inputs: dict[str, Any]) -> None:
    """``ValueError`` unless every output path can be written without losing a file the command needs.

    Callers check before any long work. ``outputs`` and ``inputs`` map a flag
    (``"--out"``) to a path or ``None`` (not given). Each output must not be a
    folder, its folder must exist, it must not be one of the inputs (the
    same file: equal resolved paths, or ``os.path.samefile`` for hard links),
    and no two outputs may be the same file: the second write would replace
    the first.
    """
    import os

    given_out = [(f, Path(p)) for f, p in outputs.items() if p is not None]
    given_in = [(f, Path(p)) for f, p in inputs.items() if p is not None]

    def same(a: Path, b: Path) -> bool:
        if a.resolve() == b.resolve():
            return True
        try:
            return a.exists() and b.exists() and os.path.samefile(a, b)
        except OSError:
            return False

    for i, (flag, path) in enumerate(given_out):
        if path.is_dir():
            raise ValueError(f"{path}: {flag}: a folder, give a file name")
        if not path.resolve().parent.is_dir():
            raise ValueError(f"{path}: {flag}: the folder {path.parent} does not exist")
        for iflag, ipath in given_in:
            if same(path, ipath):
                raise ValueError(f"{path}: {flag} is the {iflag} file: writing it would replace the input")
        for oflag, opath in given_out[:i]:
            if same(path, opath):
                raise ValueError(f"{path}: {flag} and {oflag} name the same file: give two file names")


# ---------------------------------------------------------------------------
# bundled example
# ---------------------------------------------------------------------------
def example_paths() -> tuple[Path, Path]:
    """Paths of the bundled example model and policy (``rcmdp certify --example``).

    The model is a 5-state, 2-action machine-maintenance problem with an L1
    ball; the policy repairs worn machines and meets the budget with slack.
    """
    base = Path(str(resources.files("rcmdp_lp") / "examples"))
    return base / "machine_model.json", base / "machine_policy.json"
