"""Reference files: a certified bracket of the RCMDP optimum, kept with its proofs, to be re-checked later.

:func:`save_reference` writes a :class:`rcmdp_lp.Reference` to one ``.npz`` archive and
:func:`load_reference` reads it back, so that a bracket computed once (minutes of branch and bound) can
serve as the reference of a regression test, be shipped with a benchmark, or be re-checked by someone
who does not trust the machine that computed it. The file holds every proof the result carries:

- ``meta.npy``: the UTF-8 JSON of the scalar fields (floats as :meth:`float.hex`, so that they come back
  bit for bit; ``inf`` too), ``S``, ``A``, the model digest the result was computed for, and which of
  the members below are present;
- ``policy.npy`` ``(S, A)``, ``root_values.npy`` ``(S,)``;
- ``certificate.npy`` and ``cost_certificate.npy``: the two certificates' own JSON
  (:meth:`rcmdp_lp.Certificate.to_json`) as bytes;
- ``proof_*.npy``: the arrays of the kept search tree (:class:`rcmdp_lp._bnb_proof.LowerProof`).

Loading is a parser, not a proof: it checks the structure (the schema, every member's dtype and shape
against ``S``, ``A`` and the tree's size, the field types and the documented values) and refuses
anything else with a ``ValueError`` naming the member. Whether the bracket is *true* is
:meth:`rcmdp_lp.Reference.check` against the model, which trusts nothing in the file. The file is read
with the bounds of docs/file_formats.md: a regular file only, at most ``max_bytes`` read and at most
``max_bytes`` inflated in all (each member's ``.npy`` header is checked before its data is decompressed,
so a small archive that inflates to gigabytes is refused at its header), plain numeric dtypes only
(pickles are refused), no member the format does not name.

References
----------
docs/reference.md ("Reference files").
"""

from __future__ import annotations

import io
import json
import lzma
import math
import zipfile
import zlib
from pathlib import Path
from typing import Any

import numpy as np

from ._limits import MAX_FILE_BYTES, certificate_count_error, check_max_bytes, read_regular

__all__ = ["save_reference", "load_reference", "SCHEMA", "VERSION", "MAX_REFERENCE_BYTES"]

SCHEMA = "rcmdp-reference"
VERSION = 1
#: Default bound on the bytes of a reference file and on all its members inflated: 1 GiB (a 300 s search
#: on the study's inventory keeps a tree of 37,947 boxes, 248 MB of arrays, a 6.6 MB file).
MAX_REFERENCE_BYTES = 2**30
#: Most bytes of the ``meta`` member (scalars only).
_MAX_META = 2**20
#: Longest free-text field (``epigraph``, ``upper_source``, ``method``).
_MAX_TEXT = 1000

_FLOATS = ("lower", "upper", "gap", "upper_float", "lam", "lagrangian_lower", "min_constraint", "seconds", "tol")
_INTS = ("boxes", "open_boxes")
_TEXTS = ("status", "method", "upper_source", "epigraph", "lower_check")
_PROOF = ("lo", "hi", "parent", "side", "split", "cert", "pruned", "cert_node", "cert_kernel", "cert_lam",
          "cert_values")
_META_KEYS = ("schema", "version", "S", "A", "model_digest", "fields", "members")
_OPTIONAL = ("policy", "root_values", "certificate", "cost_certificate", "proof", "proof_mc")
#: The member dtypes, exactly as :func:`save_reference` writes them.
_DTYPES = {"f": np.dtype(np.float64), "iu": np.dtype(np.int64), "b": np.dtype(np.bool_), "u": np.dtype(np.uint8)}


def _hex(x: float) -> str:
    return float(x).hex()


def _npy(arr: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.lib.format.write_array(buf, np.ascontiguousarray(arr), allow_pickle=False)
    return buf.getvalue()


def _text_member(text: str) -> np.ndarray:
    return np.frombuffer(text.encode("utf-8"), dtype=np.uint8)


def save_reference(reference: Any, path: Any) -> Path:
    """Write ``reference`` (a :class:`rcmdp_lp.Reference`) and its proofs to one ``.npz`` file, atomically.

    Parameters
    ----------
    reference : Reference
        A result of :func:`rcmdp_lp.reference_optimum` (or one read by :func:`load_reference`).
    path : str or os.PathLike
        The file to write (its directory must exist; the name is used as given, ``.npz`` is not
        appended). Written atomically: a reader never sees a half-written file.

    Returns
    -------
    pathlib.Path
        The path written.

    Notes
    -----
    Everything :meth:`rcmdp_lp.Reference.check` needs is kept: the policy, both certificates, the root's
    certificate (``root_values``) and the search tree (``lower_proof``), so that the loaded result checks
    exactly when the saved one does. The model is not stored (its digest is, and must agree with the
    certificates'); the check needs the model itself.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> import numpy as np
    >>> from rcmdp_lp import RCMDP, L1Ball, reference_optimum, save_reference, load_reference
    >>> P = np.array([[[0.6, 0.4], [0.1, 0.9]], [[0.5, 0.5], [0.2, 0.8]]])
    >>> m = RCMDP(transitions=P, costs=[[1.0, 0.2], [0.5, 0.1]], constraint_costs=[[0.0, 1.0], [0.0, 1.0]],
    ...           budget=4.0, gamma=0.8, initial=[1.0, 0.0], ambiguity=L1Ball(0.2))
    >>> ref = reference_optimum(m, time_limit=20)
    >>> f = save_reference(ref, pathlib.Path(tempfile.mkdtemp()) / "ref.npz")
    >>> back = load_reference(f)
    >>> back.lower == ref.lower and back.upper == ref.upper, back.check(m)
    (True, True)
    """
    from ._bnb import Reference
    from ._bnb_proof import LowerProof
    from ._io import atomic_write_bytes

    if not isinstance(reference, Reference):
        raise ValueError(f"`reference` must be a rcmdp_lp.Reference, got {type(reference).__name__}")
    r = reference
    shape = None
    if r.policy is not None:
        pol = np.asarray(r.policy, dtype=np.float64)
        if pol.ndim != 2:
            raise ValueError(f"`reference.policy` must have shape (S, A), got {pol.shape}")
        shape = pol.shape
    proof = r.lower_proof
    if proof is not None and not isinstance(proof, LowerProof):
        raise ValueError(f"`reference.lower_proof` must be a LowerProof or None, got {type(proof).__name__}")
    if proof is not None:
        lo = np.asarray(proof.lo)
        if lo.ndim != 3 or (shape is not None and lo.shape[1:] != shape):
            raise ValueError(f"`reference.lower_proof.lo` has shape {lo.shape}, expected (N, S, A) with "
                             f"(S, A) = {shape}")
        shape = lo.shape[1:]
    certs = [c for c in (r.certificate, r.cost_certificate) if c is not None]
    digests = {c.model_digest for c in certs}
    if len(digests) > 1:
        raise ValueError(f"`reference`'s certificates are about different models: {sorted(digests)}")
    if shape is None and certs:
        shape = (int(certs[0].S), int(certs[0].A))
    S, A = (0, 0) if shape is None else (int(shape[0]), int(shape[1]))
    if shape is None and r.root_values is not None:  # no policy, certificate or tree: only S is known
        S = int(np.asarray(r.root_values).reshape(-1).shape[0])

    members: dict[str, np.ndarray] = {}
    present = []
    if r.policy is not None:
        members["policy"] = np.asarray(r.policy, dtype=np.float64)
        present.append("policy")
    if r.root_values is not None:
        rv = np.asarray(r.root_values, dtype=np.float64)
        if rv.shape != (S,):
            raise ValueError(f"`reference.root_values` has shape {rv.shape}, expected ({S},)")
        members["root_values"] = rv
        present.append("root_values")
    for name in ("certificate", "cost_certificate"):
        c = getattr(r, name)
        if c is not None:
            members[name] = _text_member(c.to_json())
            present.append(name)
    if proof is not None:
        for k in _PROOF:
            a = np.asarray(getattr(proof, k))
            dt = np.bool_ if k == "pruned" else np.int64 if a.dtype.kind in "iub" else np.float64
            members["proof_" + k] = a.astype(dt, copy=False)
        present.append("proof")
        if proof.mc_data is not None and proof.cert_mc is not None and proof.mc_data.shape[0] > 0:
            members["proof_cert_mc"] = np.asarray(proof.cert_mc).astype(np.int64, copy=False)
            members["proof_mc_data"] = np.asarray(proof.mc_data).astype(np.float64, copy=False)
            present.append("proof_mc")
    fields: dict[str, Any] = {k: _hex(getattr(r, k)) for k in _FLOATS}
    fields.update({k: int(getattr(r, k)) for k in _INTS})
    fields.update({k: str(getattr(r, k)) for k in _TEXTS})
    meta = {"schema": SCHEMA, "version": VERSION, "S": S, "A": A,
            "model_digest": next(iter(digests)) if digests else None, "fields": fields, "members": present}
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED) as z:
        z.writestr("meta.npy", _npy(_text_member(json.dumps(meta, sort_keys=True))))
        for name, arr in members.items():
            z.writestr(name + ".npy", _npy(arr))
    return atomic_write_bytes(path, buf.getvalue())


class _Reader:
    """The members of one reference archive, read with a shared budget of inflated bytes."""

    def __init__(self, path: Path, raw: bytes, budget: int) -> None:
        self.path, self.budget = path, budget
        try:
            self.z = zipfile.ZipFile(io.BytesIO(raw))
            infos = self.z.infolist()
        except (zipfile.BadZipFile, ValueError, OSError, EOFError, RuntimeError) as exc:  # NotImplementedError too
            raise ValueError(f"{path}: not a reference file (not a readable .npz archive: {exc})") from None
        names = [i.filename for i in infos]
        if len(names) != len(set(names)):
            raise ValueError(f"{path}: the archive names a member twice")
        for i in infos:  # the writer stores or deflates; nothing else is decompressed
            if i.compress_type not in (zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED):
                raise ValueError(f"{path}: member {i.filename[:80]!r} uses compression method {i.compress_type}; "
                                 "a reference file is stored or deflated")
        self.names = set(names)

    def read(self, name: str, most: int, dtype_kind: str) -> np.ndarray:
        from ._io import _read_npy

        member = name + ".npy"
        if member not in self.names:
            raise ValueError(f"{self.path}: member `{name}` is missing")
        info = self.z.getinfo(member)
        if info.file_size > self.budget:
            raise ValueError(f"{self.path}: member `{name}` inflates to {info.file_size:,} bytes, more than the "
                             f"{self.budget:,} left of max_bytes")
        try:
            with self.z.open(info) as fh:
                arr = _read_npy(fh, most, info.file_size)
        except (zipfile.BadZipFile, OSError, EOFError, ValueError, RuntimeError, zlib.error, lzma.LZMAError) as exc:
            raise ValueError(f"{self.path}: member `{name}` is not a readable numeric array ({exc})") from None
        self.budget -= info.file_size
        want = _DTYPES[dtype_kind]
        if arr.dtype != want:  # exactly the writer's dtypes (native float64, int64, bool, uint8)
            raise ValueError(f"{self.path}: member `{name}` has dtype {arr.dtype.str}, expected {want}")
        return arr

    def text(self, name: str, most: int) -> str:
        arr = self.read(name, most, "u")
        if arr.dtype != np.uint8 or arr.ndim != 1:
            raise ValueError(f"{self.path}: member `{name}` must be a 1-d uint8 array of UTF-8 text")
        try:
            return arr.tobytes().decode("utf-8")
        except UnicodeDecodeError as exc:
            raise ValueError(f"{self.path}: member `{name}` is not UTF-8 text ({exc.reason})") from None


def _shape(path: Path, name: str, arr: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    if arr.shape != shape:
        raise ValueError(f"{path}: member `{name}` has shape {arr.shape}, expected {shape}")
    return arr


def load_reference(path: Any, *, max_bytes: int | None = None, model: Any = None) -> Any:
    """Read a reference file written by :func:`save_reference`; ``ValueError`` names what is wrong.

    Parameters
    ----------
    path : str or os.PathLike
        The ``.npz`` file.
    max_bytes : int, optional
        Most bytes read from the file, and most bytes its members may inflate to in all (default
        :data:`MAX_REFERENCE_BYTES`, 1 GiB).
    model : RCMDP, optional
        The model the reference is about. Given, the file's ``(S, A)`` must be the model's, checked
        before any member is read, so that its certificates are counted before parsing against the
        real model's size (without it, against the ``(S, A)`` the file declares, which a hostile
        file may set to ``10^7``; ``rcmdp check-reference`` passes its MODEL).

    Returns
    -------
    Reference
        The result as it was saved. Loading does not prove anything: call
        :meth:`rcmdp_lp.Reference.check` with the model.

    Raises
    ------
    ValueError
        Not a reference file, a member missing, unknown or malformed (dtype, shape, a field's type or
        value), or the limits exceeded.
    FileNotFoundError, PermissionError
        As :func:`open`.

    Examples
    --------
    See :func:`save_reference`.
    """
    from ._bnb import UNCERTIFIED_STATUSES, Reference, _LOWER_CHECKS, _STATUSES
    from ._bnb_proof import LowerProof
    from ._certify import Certificate
    from ._io import MAX_DIM, parse_json

    limit = MAX_REFERENCE_BYTES if max_bytes is None else check_max_bytes(max_bytes)
    p = Path(path)
    raw = read_regular(p, limit)
    rd = _Reader(p, raw, limit)
    meta = parse_json(rd.text("meta", _MAX_META), f"{p}: member `meta`")
    if not isinstance(meta, dict):
        raise ValueError(f"{p}: member `meta` must be a JSON object, got {type(meta).__name__}")
    if meta.get("schema") != SCHEMA:
        raise ValueError(f"{p}: not a reference file (`schema` is {meta.get('schema')!r:.60}, expected {SCHEMA!r})")
    if type(meta.get("version")) is not int or meta["version"] != VERSION:
        raise ValueError(f"{p}: `version` must be {VERSION}, got {meta.get('version')!r:.60}")
    if set(meta) != set(_META_KEYS):
        missing, extra = sorted(set(_META_KEYS) - set(meta)), sorted(set(meta) - set(_META_KEYS))
        raise ValueError(f"{p}: member `meta`: " + (f"missing {missing}" if missing else f"unknown keys {extra[:10]}"))
    S, A = meta["S"], meta["A"]
    for k, v in (("S", S), ("A", A)):
        if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= MAX_DIM:
            raise ValueError(f"{p}: `{k}` must be an integer from 0 to {MAX_DIM:,}, got {v!r:.60}")
    if model is not None:
        from ._model import RCMDP

        if not isinstance(model, RCMDP):
            raise ValueError(f"`model` must be an RCMDP or None, got {type(model).__name__}")
        if S and (S, A) != (model.S, model.A):
            raise ValueError(f"{p}: the reference is about a model with (S, A) = ({S}, {A}), the model given has "
                             f"({model.S}, {model.A})")
    digest = meta["model_digest"]
    if digest is not None and not (isinstance(digest, str) and len(digest) == 64
                                   and all(ch in "0123456789abcdef" for ch in digest)):
        raise ValueError(f"{p}: `model_digest` must be null or a 64-character SHA-256 hex string, got {digest!r:.80}")
    present = meta["members"]
    if (not isinstance(present, list) or not all(isinstance(x, str) for x in present)
            or len(set(present)) != len(present) or set(present) - set(_OPTIONAL)):
        raise ValueError(f"{p}: `members` must list distinct names among {list(_OPTIONAL)}, got {present!r:.200}")
    if S == 0 and set(present) - {"certificate", "cost_certificate"}:
        raise ValueError(f"{p}: arrays {sorted(set(present) - {'certificate', 'cost_certificate'})} need S > 0")
    if A == 0 and set(present) & {"policy", "proof", "certificate", "cost_certificate"}:
        raise ValueError(f"{p}: a policy, a certificate or a tree needs A > 0, got A = 0")
    if "proof_mc" in present and "proof" not in present:
        raise ValueError(f"{p}: `members` lists proof_mc (McCormick certificates) without a proof")
    expected = {"meta.npy"} | {n + ".npy" for n in present if n not in ("proof", "proof_mc")}
    if "proof" in present:
        expected |= {f"proof_{k}.npy" for k in _PROOF}
    if "proof_mc" in present:
        expected |= {"proof_cert_mc.npy", "proof_mc_data.npy"}
    if rd.names != expected:
        extra, missing = sorted(rd.names - expected), sorted(expected - rd.names)
        raise ValueError(f"{p}: " + (f"unknown member(s) {extra[:10]}" if extra else f"member(s) {missing} missing"))

    fields = meta["fields"]
    names = set(_FLOATS) | set(_INTS) | set(_TEXTS)
    if not isinstance(fields, dict) or set(fields) != names:
        got = sorted(fields) if isinstance(fields, dict) else type(fields).__name__
        raise ValueError(f"{p}: `fields` must hold exactly {sorted(names)}, got {got}")
    kw: dict[str, Any] = {}
    for k in _FLOATS:
        v = fields[k]
        try:
            if not isinstance(v, str) or len(v) > 40:
                raise ValueError
            kw[k] = float.fromhex(v)
        except (ValueError, OverflowError):
            raise ValueError(f"{p}: field `{k}` must be a float in float.hex form, got {v!r:.60}") from None
    for k in _INTS:
        v = fields[k]
        if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v < 2**63:
            raise ValueError(f"{p}: field `{k}` must be a non-negative integer, got {v!r:.60}")
        kw[k] = v
    for k in _TEXTS:
        v = fields[k]
        if not isinstance(v, str) or len(v) > _MAX_TEXT:
            raise ValueError(f"{p}: field `{k}` must be a string of at most {_MAX_TEXT} characters, got {v!r:.60}")
        kw[k] = v
    statuses = _STATUSES + UNCERTIFIED_STATUSES
    if kw["status"] not in statuses:
        raise ValueError(f"{p}: field `status` must be one of {statuses}, got {kw['status']!r:.60}")
    if kw["lower_check"] not in _LOWER_CHECKS:
        raise ValueError(f"{p}: field `lower_check` must be one of {_LOWER_CHECKS}, got {kw['lower_check']!r:.60}")

    budget = limit  # entries: at most what the inflated bytes can hold
    kw["policy"] = (_shape(p, "policy", rd.read("policy", S * A, "f"), (S, A)).astype(np.float64)
                    if "policy" in present else None)
    if kw["policy"] is not None:
        pol = kw["policy"]
        if not (np.all(np.isfinite(pol)) and np.all(pol >= 0.0)
                and np.all(np.abs(pol.sum(axis=1) - 1.0) <= 1e-9 * max(A, 1))):
            raise ValueError(f"{p}: member `policy` must hold finite non-negative rows summing to 1")
    kw["root_values"] = (_shape(p, "root_values", rd.read("root_values", S, "f"), (S,)).astype(np.float64)
                         if "root_values" in present else None)
    for name in ("certificate", "cost_certificate"):
        if name in present:
            text = rd.text(name, budget)
            if why := certificate_count_error(text, S, A):  # refused before parsing (json.loads could cost GBs)
                raise ValueError(f"{p}: member `{name}` holds {why}")
            try:  # the bound of any certificate file (rcmdp verify's), whatever max_bytes allows the archive
                c = Certificate.from_json(text, max_bytes=min(limit, MAX_FILE_BYTES))
            except ValueError as exc:
                raise ValueError(f"{p}: member `{name}`: {exc}") from None
            if digest is not None and c.model_digest != digest:
                raise ValueError(f"{p}: member `{name}` is about model {c.model_digest[:16]}, the file's "
                                 f"`model_digest` is {digest[:16]}")
            if S and (c.S, c.A) != (S, A):
                raise ValueError(f"{p}: member `{name}` has (S, A) = ({c.S}, {c.A}), the file's is ({S}, {A})")
            kw[name] = c
        else:
            kw[name] = None
    if (digest is None) != (kw["certificate"] is None and kw["cost_certificate"] is None):
        raise ValueError(f"{p}: `model_digest` must be the certificates' model digest, and null without "
                         f"certificates; got {digest!r:.20} with{'out' if 'certificate' not in present else ''} "
                         "certificates")

    proof = None
    if "proof" in present:
        parent = rd.read("proof_parent", budget // 8, "iu")
        if parent.ndim != 1 or parent.size < 1:
            raise ValueError(f"{p}: member `proof_parent` must be a non-empty 1-d array, got shape {parent.shape}")
        N = int(parent.size)
        cert_node = rd.read("proof_cert_node", budget // 8, "iu")
        if cert_node.ndim != 1:
            raise ValueError(f"{p}: member `proof_cert_node` must be 1-d, got shape {cert_node.shape}")
        M = int(cert_node.size)
        arrs: dict[str, np.ndarray] = {"parent": parent, "cert_node": cert_node}
        spec = {"lo": ((N, S, A), "f"), "hi": ((N, S, A), "f"), "side": ((N,), "iu"), "split": ((N, 3), "f"),
                "cert": ((N,), "iu"), "pruned": ((N,), "b"), "cert_kernel": ((M,), "iu"), "cert_lam": ((M,), "f"),
                "cert_values": ((M, S), "f")}
        for k, (shp, kind) in spec.items():
            arrs[k] = _shape(p, "proof_" + k, rd.read("proof_" + k, math.prod(shp), kind), shp)
        for k in ("parent", "side", "cert", "cert_node", "cert_kernel"):
            arrs[k] = arrs[k].astype(np.int64)
        mc: dict[str, Any] = {}
        if "proof_mc" in present:
            from ._bnb_mccormick import mc_dim

            mc["cert_mc"] = _shape(p, "proof_cert_mc", rd.read("proof_cert_mc", M, "iu"), (M,)).astype(np.int64)
            data = rd.read("proof_mc_data", budget // 8, "f")
            D = mc_dim(S, A)
            if data.ndim != 2 or data.shape[1] != D:
                raise ValueError(f"{p}: member `proof_mc_data` must have shape (Q, {D}), got {data.shape}")
            mc["mc_data"] = data
        proof = LowerProof(**{k: arrs[k] for k in _PROOF}, **mc)
    kw["lower_proof"] = proof
    return Reference(**kw)
