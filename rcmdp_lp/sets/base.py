"""The ambiguity-set protocol: what a set provides so that every algorithm works with it (docs/sets.md).

An ambiguity set is an immutable description (a radius, a ``support_only``
flag, and whatever parameters the set has) together with the algorithms
that optimise over it. Every algorithm of the package talks to a set only
through the methods below; none of them asks which class it holds. Adding a
set means writing one module with one subclass and one
:func:`register` line in :mod:`rcmdp_lp.sets`.

What a set declares
-------------------
``rectangularity`` says which algorithms apply:

* ``"sa"``: s,a-rectangular (the adversary picks every row ``p_{s,a}``
  independently). Row-wise worst cases (:meth:`AmbiguitySet.worst_rows`),
  robust evaluation by adversary policy iteration or value iteration, the
  LP routes, certificates and ``verify``, robust policy iteration and the
  policy-gradient solvers all apply. Every set shipped today is ``"sa"``.
* ``"s"``: s-rectangular (the adversary's budget is shared by the actions
  of a state): the worst case depends on the policy's weights ``pi(.|s)``,
  so a set of this kind must implement :meth:`AmbiguitySet.worst_state`
  (the joint per-state choice); the row-wise entry points refuse it.
* ``"none"``: not rectangular (e.g. a finite set of whole kernels): the
  robust value is not a per-state fixed point; such a set answers the
  whole-policy questions itself (:meth:`AmbiguitySet.best_response`,
  :meth:`AmbiguitySet.robust_evaluation`, :meth:`AmbiguitySet.certificate`,
  :meth:`AmbiguitySet.verify_evidence`, :meth:`AmbiguitySet.box_solution`;
  :class:`rcmdp_lp.ScenarioSet`), and the row-wise entry points refuse it.

:meth:`AmbiguitySet.require` is the one check an entry point calls.

Builder and verifier
--------------------
The exact side has two independent implementations per set, both in the
set's module: the certificate *builder*'s (``exact_*`` methods, on the
:class:`rcmdp_lp._exact.QA` / ``RowQ`` representation) and the
*verifier*'s (``verify_*`` methods, on the integer ``(N, D)`` pairs of
:mod:`rcmdp_lp._verify`). The verifier calls only ``verify_*`` methods, and
those use only the verifier's helpers.
"""

from __future__ import annotations

import abc
import json
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from .._validation import as_float_array, restore_frozen

__all__ = ["AmbiguitySet", "RECTANGULARITIES", "WORST_METHODS", "register", "unregister", "registered",
           "ambiguity_from_dict", "check_ambiguity", "expected_sets"]

#: The values of :attr:`AmbiguitySet.rectangularity`.
RECTANGULARITIES = ("sa", "s", "none")
#: The float row methods every ``"sa"`` set implements in :meth:`AmbiguitySet.worst_rows`.
WORST_METHODS = ("fast", "numpy")


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=np.float64, copy=True)
    a.setflags(write=False)
    return a


def _array_bytes(a: np.ndarray) -> bytes:
    """Shape and little-endian float64 bytes of ``a``: a digest's view of an array."""
    a = np.ascontiguousarray(a, dtype="<f8")
    return repr(a.shape).encode() + a.tobytes()


@dataclass(frozen=True, eq=False)
class AmbiguitySet(abc.ABC):
    """Base class and protocol of the ambiguity sets (docs/sets.md, "The set protocol").

    Attributes
    ----------
    radius : ndarray
        Read-only float64 array of radii ``psi >= 0``: 0-d, or any shape that
        broadcasts against the batch of nominal rows (``(S, A)`` in a model).
    support_only : bool
        If True, ``p`` must vanish wherever the nominal row does. Off by
        default: the paper's set is the whole simplex around ``pbar``.

    Class attributes
    ----------------
    kind : str
        The JSON tag (``"l1"``, ...), unique among registered sets.
    rectangularity : {"sa", "s", "none"}
        Which algorithms apply (module docstring).
    extra_fields : tuple of str
        JSON keys beyond ``kind``, ``radius`` and ``support_only``; all required.
    needs_multipliers : bool
        Certificates carry one exact dual multiplier per row (``evidence.lam``).
    exact_csr : bool
        The set gives exact worst-case rows on sparse (CSR) nominal rows
        (:meth:`exact_rows_csr`, the builder's side) and checks them
        (:meth:`verify_row_values_csr`, :meth:`verify_outside_csr`, the
        verifier's side, written apart from the builder's as for dense rows):
        certificates of sparse models and the exact root bound of their
        reference bracket. :func:`register` refuses a set that declares it
        without all three.
    """

    radius: Any
    support_only: bool = field(default=False, kw_only=True)
    kind: ClassVar[str] = "base"
    rectangularity: ClassVar[str] = "sa"
    extra_fields: ClassVar[tuple[str, ...]] = ()
    needs_multipliers: ClassVar[bool] = False
    exact_csr: ClassVar[bool] = False

    def __post_init__(self) -> None:
        r = as_float_array(self.radius, "radius", nonnegative=True)
        object.__setattr__(self, "radius", _readonly(r))
        if not isinstance(self.support_only, (bool, np.bool_)):
            raise ValueError(f"`support_only` must be a bool, got {self.support_only!r}")
        object.__setattr__(self, "support_only", bool(self.support_only))

    # -- declaration --------------------------------------------------------
    def require(self, rectangularity: str, what: str) -> None:
        """Raise ``ValueError`` unless this set is of the given rectangularity (entry points call it)."""
        if self.rectangularity != rectangularity:
            raise ValueError(f"{what} needs an {rectangularity}-rectangular ambiguity set, got "
                             f"{type(self).__name__} (rectangularity {self.rectangularity!r})")

    # -- shape handling ---------------------------------------------------
    def radius_for(self, batch_shape: tuple[int, ...]) -> np.ndarray:
        """Broadcast the radius to ``batch_shape`` (the nominal's ``shape[:-1]``)."""
        try:
            return np.broadcast_to(self.radius, batch_shape)
        except ValueError:
            raise ValueError(
                f"`radius` has shape {self.radius.shape}, expected a scalar or a shape "
                f"that broadcasts to {tuple(batch_shape)}"
            ) from None

    def weights_for(self, shape: tuple[int, ...]) -> np.ndarray:
        """Weights of the norm, broadcast to the nominal's ``shape`` (ones unless the set has weights)."""
        return np.ones(shape)

    def row_weights(self, shape: tuple[int, ...]) -> np.ndarray | None:
        """Per-row data ``W`` ``(R, S)`` the row algorithms take, for nominal rows of ``shape`` ``(..., S)``.

        ``None`` for sets without per-entry parameters (L1, L-infinity).
        """
        return None

    def __setstate__(self, state: dict) -> None:
        """Unpickling (and ``copy.deepcopy``) keeps the set's arrays read-only (``restore_frozen``)."""
        restore_frozen(self, state)

    def validate(self, S: int, A: int) -> None:
        """Check the set's parameters against a model with ``S`` states and ``A`` actions (``ValueError``)."""
        self.radius_for((S, A))

    # -- float geometry -----------------------------------------------------
    @abc.abstractmethod
    def norm(self, diff: np.ndarray) -> np.ndarray:
        """The set's norm of ``p - pbar`` along the last axis (float)."""

    def contains(self, p: Any, nominal: Any, *, tol: float = 1e-9) -> np.ndarray:
        """Float membership test, row by row, with absolute tolerance ``tol``.

        Returns a boolean array of shape ``nominal.shape[:-1]``: rows of ``p``
        that are on the simplex, within the radius and (with
        ``support_only``) on the nominal's support.
        """
        p = np.asarray(p, dtype=np.float64)
        nominal = np.asarray(nominal, dtype=np.float64)
        ok = (p >= -tol).all(axis=-1) & (np.abs(p.sum(axis=-1) - 1.0) <= tol)
        ok &= self.norm(p - nominal) <= self.radius_for(nominal.shape[:-1]) + tol
        if self.support_only:
            ok &= (np.where(nominal > 0, 0.0, np.abs(p)) <= tol).all(axis=-1)
        return ok

    # -- float worst cases (rectangularity "sa") ----------------------------
    @abc.abstractmethod
    def worst_rows(self, P: np.ndarray, v: np.ndarray, psi: np.ndarray, W: np.ndarray | None,
                   method: str = "fast") -> tuple[np.ndarray, np.ndarray]:
        """``(p, p @ v)``: maximising rows for nominal rows ``P`` ``(R, S)``, ``R, S >= 1``.

        ``psi`` ``(R,)`` are the rows' radii, ``W`` what :meth:`row_weights`
        returned. ``method="fast"`` is the compiled default, ``"numpy"`` a
        second, independent implementation kept for cross-checks. Inputs
        are validated by the caller (rows on the simplex, C-contiguous).
        """

    def worst_rows_checked(self, P: np.ndarray, v: np.ndarray, psi: np.ndarray, W: np.ndarray | None):
        """Optional fused ``(p, p @ v, row_sums, row_flags)`` (input check in the same pass), or ``None``."""
        return None

    def worst_rows_into(self, P: np.ndarray, v: np.ndarray, psi: np.ndarray, W: np.ndarray | None,
                        rows: np.ndarray, out: np.ndarray) -> None:
        """Write the worst-case rows ``rows`` (indices into the validated dense rows ``P`` ``(R, S)``) into ``out[rows]``.

        Adversary policy iteration's in-place row replacement. Default: the
        rows of :meth:`worst_rows` on the gathered rows; a set whose kernel
        can write the rows in place overrides it (no batch-sized temporaries).
        """
        Knew, _ = self.worst_rows(np.ascontiguousarray(P[rows]), v, psi[rows], None if W is None else W[rows], "fast")
        out[rows] = Knew

    def worst_values(self, P: np.ndarray, v: np.ndarray, psi: np.ndarray, W: np.ndarray | None) -> np.ndarray:
        """``max_{p in set_r} p . v`` for validated dense rows ``P`` ``(R, S)``, ``S >= 2`` (the robust Bellman operator).

        Default: the values of :meth:`worst_rows` (``"fast"``); a set that
        can skip forming the rows overrides it.
        """
        return self.worst_rows(P, v, psi, W, "fast")[1]

    def worst_values_checked(self, P: np.ndarray, v: np.ndarray, psi: np.ndarray, W: np.ndarray | None):
        """Optional fused ``(p @ v, row_sums, row_flags)`` without the rows ``p``, or ``None`` (the default).

        What :func:`rcmdp_lp.worst_case_values` uses on dense rows: a set
        with a kernel that reads each row once and writes nothing of its
        size overrides it; ``None`` makes the caller use :meth:`worst_rows`.
        """
        return None

    # -- the adversary's response to a fixed policy (every rectangularity) ----
    def policy_worst_kernel(self, model: Any, pi: np.ndarray, v: np.ndarray,
                            method: str = "fast") -> tuple[np.ndarray, np.ndarray]:
        """``(K, K @ v)``: a kernel ``(S, A, S)`` of the set maximising ``sum_a pi(a|s) K[s, a] . v`` at every state.

        The policy-aware worst case behind adversary policy iteration
        (:func:`rcmdp_lp._adversary.best_response`) and the robust Bellman
        operator. For ``"sa"`` sets (this default) every row is maximised on
        its own, so ``pi`` is not used; ``"s"`` sets override it with the
        joint per-state choice, which depends on ``pi(.|s)``. ``model`` is an
        :class:`rcmdp_lp.RCMDP` with this set; ``v`` has shape ``(S,)``.
        """
        from .._worst import worst_rows  # the cycle-free wrapper (S = 1, empty batches, method "lp")

        S, A = model.S, model.A
        if model.is_sparse:  # CSR rows: K is a csr_array (S*A, S) (docs/sparse.md)
            self.check_sparse("the worst case")
            P = model.transitions
            psi = np.ascontiguousarray(self.radius_for((S, A)), dtype=np.float64).reshape(-1)
            K, Kv = self.worst_rows_csr(P, v, psi, self.csr_weights(P, (S, A, S)))
            return K, Kv.reshape(S, A)
        P = model.transitions.reshape(S * A, S)
        psi = np.ascontiguousarray(self.radius_for((S, A)), dtype=np.float64).reshape(-1)
        K, Kv = worst_rows(P, v, self, psi, self.row_weights((S, A, S)), method)
        return K.reshape(S, A, S), Kv.reshape(S, A)

    def improving(self, pi: np.ndarray, gain: np.ndarray, threshold: Any) -> np.ndarray:
        """Boolean ``(S, A)`` mask of kernel rows adversary policy iteration replaces.

        ``gain = Knew @ v - K @ v`` ``(S, A)`` (non-negative up to rounding);
        ``threshold`` ``(S, A)``, each row's rounding scale
        (:func:`rcmdp_lp._adversary.gain_threshold`), or a scalar.
        ``"sa"`` sets (this default) replace each row that gains more than
        ``threshold``; ``"s"`` sets replace all rows of a state whose
        policy-weighted gain ``sum_a pi(a|s) gain[s, a]`` does.
        """
        return gain > threshold

    def best_response(self, model: Any, pi: np.ndarray, c: np.ndarray, K0: np.ndarray | None, *,
                      max_iter: int, rtol: float, floor: float) -> tuple[np.ndarray, np.ndarray, int] | None:
        """Override for sets whose adversary is not found by policy iteration; ``None`` (this default) otherwise.

        Returns ``(v, K, iterations)`` like :func:`rcmdp_lp._adversary.best_response`:
        ``K`` a kernel of the set attaining the robust value of ``pi`` for
        stage costs ``c`` ``(S, A)`` and ``v = v^pi_K`` ``(S,)``. ``"none"``
        sets (e.g. a finite set of whole kernels) implement it.
        """
        return None

    # -- s-rectangular sets (SRectL1Ball, rcmdp_lp/sets/srect_l1.py): hooks with row-wise defaults --
    def joint_worst_case(self, P: np.ndarray, v: np.ndarray, pi: np.ndarray, method: str) -> tuple[np.ndarray, np.ndarray]:
        """``(K (S, A, S), K @ v (S, A))``: the joint per-state worst case of an ``"s"`` set against ``pi``.

        Serves :func:`rcmdp_lp.worst_case` with ``policy``; inputs validated.
        """
        raise ValueError(f"{type(self).__name__} has no joint per-state worst case (rectangularity "
                         f"{self.rectangularity!r})")  # pragma: no cover - only "s" sets reach it

    def has_joint_worst_case(self) -> bool:
        """True for an ``"s"`` set that implements the joint per-state choice (overrides :meth:`policy_worst_kernel`).

        Entry points that evaluate or certify a policy accept such sets and refuse other ``"s"`` sets.
        """
        return self.rectangularity == "s" and type(self).policy_worst_kernel is not AmbiguitySet.policy_worst_kernel

    def radius_violation(self, K: np.ndarray, P: np.ndarray, radius: np.ndarray) -> float:
        """Largest float excess of the norm of ``K - P`` over the radius (``"sa"``: per row; ``"s"``: per state)."""
        return float(np.max(self.norm(K - P) - radius))

    def kernel_violation(self, K: np.ndarray, P: np.ndarray, radius: np.ndarray) -> float:
        """Largest float violation of the set by a dense kernel ``K`` ``(S, A, S)`` (nominal ``P``, radius ``(S, A)``).

        The maximum of ``-min K``, the rows' ``|sum - 1|``, :meth:`radius_violation`
        and, with ``support_only``, ``max |K|`` off the nominal's support; 0
        when ``K`` is in the set exactly (``RobustEvaluation.kernel_violation``).
        """
        from ._kernels import off_support_max

        S = P.shape[-1]
        # one reduction each, no temporaries of K's size: -min(K), the row sums by BLAS
        viol = max(-float(K.min()), float(np.max(np.abs(K @ np.ones(S) - 1.0))), 0.0)
        viol = max(viol, self.radius_violation(K, P, radius))
        if self.support_only:
            viol = max(viol, off_support_max(np.ascontiguousarray(K, dtype=np.float64).reshape(-1, S),
                                             np.ascontiguousarray(P, dtype=np.float64).reshape(-1, S)))
        return viol

    def lp_robust_values(self, model: Any, pi: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray, str] | None:
        """``(v, K, solver)`` of ``robust_evaluate(method="lp")`` for sets with their own LP; ``None``: the row-wise dual LP."""
        return None

    def box_pi(self, model: Any, c: np.ndarray, lo: np.ndarray, hi: np.ndarray, *, policy: np.ndarray | None = None,
               kernel: np.ndarray | None = None, max_iter: int = 1000) -> Any:
        """A set's own ``min_{lo <= pi <= hi} vhat^pi`` (:func:`rcmdp_lp._mdp.box_pi`); ``None``: the greedy-fill iteration."""
        return None

    def exact_improving(self, X: Any, K: Any, Knew: Any, vq: Any, gain: np.ndarray) -> np.ndarray:
        """Builder: rows exact adversary policy iteration replaces (``gain`` holds the signs of ``Knew.v - K.v``)."""
        return np.asarray(gain > 0, dtype=bool)

    def verify_policy_row_values(self, NP: np.ndarray, Npsi: np.ndarray, Dpsi: int, Nu: np.ndarray, Du: int,
                                 lam: tuple[np.ndarray, int] | None, Npi: np.ndarray, Dpi: int, S: int,
                                 A: int) -> tuple[np.ndarray, np.ndarray, int]:
        """Verifier: :meth:`verify_row_values` for sets whose bound needs the policy ``Npi / Dpi`` (``"s"`` sets)."""
        return self.verify_row_values(NP, Npsi, Dpsi, Nu, Du, lam, S, A)

    # -- s-rectangular sets: reference bounds --
    def exact_box_row_values(self, X: Any, model: Any, cost: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                             v: np.ndarray, vq: Any) -> tuple[np.ndarray, np.ndarray]:
        """Reference bounds: exact ``w_r = p_r . v`` for the rows of ONE kernel ``p`` of the set, as ``(num, den)``.

        :class:`rcmdp_lp._bnb_exact.ExactBoxChecker` bounds the box-restricted
        robust Bellman operator from below by
        ``(T_B v)(s) >= min_{pi_s in B_s} sum_a pi_s(a) (cost(s, a) + gamma w_{s,a})``,
        which holds for any kernel exactly inside the set (the adversary may
        always play it; docs/reference.md, "s-rectangular sets"). ``X`` is the
        builder's exact view of the model (``rcmdp_lp._certify._Exact``),
        ``cost`` ``(S, A)`` the float stage cost of the bound, ``lo``/``hi``
        the box, ``v`` ``(S,)`` float values and ``vq`` the same as a ``QA``.
        Row-wise sets (this default): the exact worst rows against ``v``,
        which attain ``max_p p . v`` row by row, so the bound is the
        operator itself. Returns integer object arrays ``num``, ``den``
        ``(S*A,)``: ``w_r = num[r] / den[r]``.
        """
        from fractions import Fraction

        rows, _ = X.exact_rows([Fraction(int(n), vq.D) for n in vq.N.reshape(-1)], vq)
        return rows.N.dot(vq.N), rows.D * vq.D

    # -- LP reference (cvxpy) ---------------------------------------------
    def lp_cap(self, W: np.ndarray | None, R: int) -> np.ndarray:
        """Per-row radius at which the ball holds the whole simplex (the LP caps radii there)."""
        return np.full(R, 2.0)

    @abc.abstractmethod
    def lp_constraints(self, cp: Any, p: Any, P: np.ndarray, psi: np.ndarray, W: np.ndarray | None) -> list:
        """cvxpy constraints ``p - P`` within the ball, row by row (``p`` an ``(R, S)`` nonnegative variable).

        The simplex and ``support_only`` constraints are added by the caller.
        """

    @abc.abstractmethod
    def lp_dual_constraints(self, cp: Any, z: Any, alpha: Any, diff: Any, P: np.ndarray, psi: np.ndarray,
                            W: np.ndarray | None) -> list:
        """cvxpy constraints making ``z_r >= max_{p in set_r} p . u`` via the LP dual (docs/evaluation.md).

        ``diff`` is the ``(R, S)`` expression ``u - alpha_r`` with ``alpha`` the
        free ``(R,)`` multiplier of the simplex constraint.
        """

    # -- exact side, certificate builder ------------------------------------
    def exact_greedy_rows(self, NP: np.ndarray, psi: Any, order: np.ndarray):
        """Builder: exact maximising rows (``RowQ``) against values sorted by ``order`` (greedy sets)."""
        raise NotImplementedError(f"{type(self).__name__} has no exact greedy rows: override exact_rows "
                                  "and exact_bound_and_kernel")

    def exact_rows(self, X: Any, v: list, vq: Any) -> tuple[Any, Any]:
        """Builder: exactly optimal rows against exact values ``v`` and per-row evidence (or None).

        ``X`` is the builder's exact view of the model (``rcmdp_lp._certify._Exact``:
        ``NP``, ``psi``, ``W`` exact, ``Pf``, ``psif``, ``Wf`` float), ``vq`` the
        values as a ``QA``.
        """
        return self.exact_greedy_rows(X.NP, X.psi, np.argsort(vq.N, kind="stable")), None

    def exact_bound_and_kernel(self, X: Any, v: np.ndarray, vq: Any) -> tuple[np.ndarray, Any, np.ndarray | None]:
        """Builder: ``(B, K, lam)`` for float values ``v``: exact upper bounds ``B_r >= max_p p.v``,
        a kernel ``K`` exactly inside the set, and per-row multipliers (``needs_multipliers`` sets)."""
        K = self.exact_greedy_rows(X.NP, X.psi, np.argsort(v, kind="stable"))
        return K.dot(vq), K, None

    # -- exact side, verifier (independent of the builder) ------------------
    @abc.abstractmethod
    def verify_row_values(self, NP: np.ndarray, Npsi: np.ndarray, Dpsi: int, Nu: np.ndarray, Du: int,
                          lam: tuple[np.ndarray, int] | None, S: int, A: int) -> tuple[np.ndarray, np.ndarray, int]:
        """Verifier: exact upper bounds on ``max_p p . u`` per row, as ``(num, drow, dglob)``.

        Row ``r``'s bound is ``num[r] / (drow[r] * dglob)``. ``NP`` are integer
        numerators of the nominal rows (the exact row is ``NP[r] / sum(NP[r])``),
        ``Npsi / Dpsi`` the radii, ``Nu / Du`` the values, ``lam`` the
        certificate's multipliers ``(Nl (R,), Dl)`` for ``needs_multipliers`` sets.
        """

    @abc.abstractmethod
    def verify_sizes(self, dev: np.ndarray, unit: np.ndarray, S: int, A: int) -> tuple[np.ndarray, np.ndarray]:
        """Verifier: the exact norm of ``K - pbar`` per row as ``(size, unit)``, i.e. ``size / unit``.

        ``dev`` holds the integers ``|K - pbar|`` over the per-row ``unit``; the
        row is in the set iff ``size / unit <= psi``.
        """

    # -- sparse rows -- (docs/sparse.md): worst cases on scipy.sparse CSR rows -----------------------------
    def verify_row_values_csr(self, indptr: np.ndarray, indices: np.ndarray, NP: np.ndarray, Npsi: np.ndarray,
                              Dpsi: int, Nu: np.ndarray, Du: int, S: int, A: int) -> tuple[np.ndarray, np.ndarray, int]:
        """Verifier: :meth:`verify_row_values` on CSR nominal rows (``exact_csr`` sets implement it).

        ``indptr``, ``indices`` are the nominal's CSR structure (``S A`` rows,
        row ``s A + a``), ``NP`` the integer numerators of its stored entries
        (row ``r`` is exactly ``NP / sum(NP)`` over its entries), ``Npsi /
        Dpsi`` the radii per row (shape ``(S A,)``), ``Nu / Du`` the values.
        Returns ``(num, drow, dglob)``: row ``r``'s exact upper bound on
        ``max_p p . u`` is ``num[r] / (drow[r] * dglob)``. This default refuses.
        """
        raise ValueError(f"{type(self).__name__} has no verifier for certificates of sparse models")

    def verify_outside_csr(self, indptr: np.ndarray, indices: np.ndarray, NP: np.ndarray, Kptr: np.ndarray,
                           Kidx: np.ndarray, NK: np.ndarray, DK: np.ndarray, Npsi: np.ndarray, Dpsi: int,
                           S: int, A: int) -> np.ndarray:
        """Verifier: boolean per row, the CSR witness row ``NK / DK[r]`` lies outside the set (exactly).

        ``Kptr``, ``Kidx``, ``NK`` are the witness kernel's CSR rows and integer
        numerators, ``DK`` one denominator per row; the other arguments as in
        :meth:`verify_row_values_csr`. Non-negativity, row sums and the
        support (``support_only``) are checked by the verifier itself. This
        default refuses.
        """
        raise ValueError(f"{type(self).__name__} has no verifier for certificates of sparse models")

    def check_sparse(self, what: str) -> None:
        """Raise ``ValueError`` unless this set has worst cases on sparse (CSR) rows; ``what`` names the caller.

        This default refuses; sets that implement :meth:`worst_rows_csr`
        (L1, L-infinity, weighted L1 with ``support_only``) override it.
        """
        raise ValueError(f"{what} with {type(self).__name__} does not support sparse transitions yet; use "
                         "model.to_dense() (docs/sparse.md lists what supports sparse models)")

    def exact_rows_csr(self, indptr: np.ndarray, indices: np.ndarray, data: np.ndarray, S: int, v: np.ndarray,
                       psi: np.ndarray) -> tuple[Any, np.ndarray]:
        """Exact worst-case rows against float ``v`` on CSR nominal rows, and their exact values.

        Sets with ``exact_csr = True`` implement it; the contract is that of
        :func:`rcmdp_lp._sparse_cert.l1_exact_rows_csr` (a ``RationalCSR``
        exactly inside the set, and the numerators of ``K_r . v``). This
        default refuses.
        """
        raise ValueError(f"{type(self).__name__} has no exact worst-case rows on sparse (CSR) rows; use "
                         "model.to_dense() for this set")

    def csr_weights(self, P: Any, shape: tuple[int, ...]) -> np.ndarray | None:
        """The set's per-entry data at the stored entries of the CSR rows ``P`` (aligned with ``P.data``).

        ``shape`` is the nominal's dense shape (``(S, A, S)`` in a model,
        ``(R, S)`` for rows). ``None`` for sets without per-entry parameters.
        """
        return None

    def worst_rows_csr(self, P: Any, v: np.ndarray, psi: np.ndarray, W: np.ndarray | None) -> tuple[Any, np.ndarray]:
        """``(K, K @ v)`` for canonical CSR nominal rows ``P`` ``(R, S)``: ``K`` a canonical ``csr_array``.

        ``psi`` ``(R,)`` radii, ``W`` what :meth:`csr_weights` returned.
        Unvalidated (the model validated its rows). Default: refuse
        (:meth:`check_sparse`).
        """
        self.check_sparse("worst cases on sparse rows")
        raise NotImplementedError  # pragma: no cover - check_sparse raised, or the subclass overrides both

    def worst_values_csr(self, P: Any, v: np.ndarray, psi: np.ndarray, W: np.ndarray | None) -> np.ndarray:
        """``max_{p in set_r} p . v`` per CSR row without forming the rows (default: :meth:`worst_rows_csr`)."""
        return self.worst_rows_csr(P, v, psi, W)[1]

    def worst_values_csr_checked(self, P: Any, v: np.ndarray, psi: np.ndarray, S: int, tol: float
                                 ) -> np.ndarray | None:
        """Optional: :meth:`worst_values_csr` on CSR rows not validated yet, checked in the same pass.

        Returns the values, or ``None`` when the rows are not canonical,
        positive and summing to 1 within ``tol`` as they are, or when the set
        has no such kernel (this default); the caller then validates the rows
        and calls :meth:`worst_values_csr`.
        """
        return None

    def norm_csr(self, D: Any, shape: tuple[int, ...]) -> np.ndarray:
        """The set's norm of the sparse differences ``D = K - P`` (CSR ``(R, S)``) per row (float)."""
        self.check_sparse("the norm of sparse rows")
        raise NotImplementedError  # pragma: no cover

    # -- ScenarioSet (rcmdp_lp/sets/scenario.py): what non-rectangular sets answer themselves --
    @classmethod
    def json_array_fields(cls) -> tuple[str, ...]:
        """The :meth:`to_dict` keys that hold arrays (model files may store them in the ``.npz`` sibling)."""
        return ("radius", *cls.extra_fields)

    def verify_value_rows(self) -> int:
        """Vectors of ``S`` values a certificate of this set holds besides ``u`` and ``w`` (default 0).

        Bounds the size of a genuine certificate before its JSON is parsed
        (:func:`rcmdp_lp._certify.certificate_count_error`); a scenario set's
        certificates hold one per kernel.
        """
        return 0

    def exact_arrays(self) -> list[np.ndarray]:
        """The set's float data whose exact size bounds a certificate's numbers (:func:`rcmdp_lp._limits.model_bits`)."""
        return [np.asarray(getattr(self, name)) for name in self.json_array_fields()]

    def robust_evaluation(self, model: Any, pi: np.ndarray, *, which: str, method: str) -> Any:
        """A set's own :class:`rcmdp_lp.RobustEvaluation` of the validated policy ``pi``, or ``None`` (default).

        Non-rectangular sets answer here: their robust value is not the
        fixed point of a robust Bellman operator, so the residual and
        kernel checks of :func:`rcmdp_lp.robust_evaluate` do not apply.
        """
        return None

    def certificate(self, model: Any, pi: np.ndarray, *, which: str, threshold: Any, source: str,
                    t0: float) -> Any:
        """A set's own :class:`rcmdp_lp.Certificate` builder (``pi`` canonical), or ``None`` (default)."""
        return None

    def verify_evidence(self, model: Any, ev: dict[str, Any], data: Any, fails: list[str]) -> None:
        """Verifier side for sets whose certificates :meth:`certificate` builds (``"none"`` sets).

        Appends one line per failed check to ``fails``; ``data`` holds the
        verifier's exact view of the policy, costs, ``p0`` and the stored
        evidence (:func:`rcmdp_lp._verify._check`).
        """
        raise ValueError(f"{type(self).__name__} has no verifier for certificates of rectangularity "
                         f"{self.rectangularity!r}")

    def box_solution(self, model: Any, c: np.ndarray, lo: np.ndarray, hi: np.ndarray, *,
                     policy: np.ndarray | None, max_iter: int) -> Any:
        """``"none"`` sets: :func:`rcmdp_lp._mdp.box_pi`'s answer (a policy of the box, its robust values and a
        valid lower bound on ``min_{pi in box} vhat^pi(p0)``); rectangular sets never get here."""
        raise ValueError(f"{type(self).__name__} (rectangularity {self.rectangularity!r}) has no box solver")

    # -- serialisation, identity, description ---------------------------
    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready description (floats are exact: repr round-trips)."""
        d: dict[str, Any] = {"kind": self.kind, "radius": self.radius.tolist(), "support_only": self.support_only}
        for name in self.extra_fields:
            d[name] = np.asarray(getattr(self, name)).tolist()
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "AmbiguitySet":
        """Inverse of :meth:`to_dict`, strict about keys (unknown or missing ones raise ``ValueError``)."""
        allowed = {"kind", "radius", "support_only", *cls.extra_fields}
        unknown = sorted(set(d) - allowed)
        if unknown:
            raise ValueError(f"`ambiguity` has unknown field(s) {', '.join(repr(k) for k in unknown)} for kind "
                             f"{cls.kind!r}; allowed: {', '.join(sorted(allowed))}")
        if "radius" not in d:
            raise ValueError("`ambiguity.radius` is missing, expected a number or an (S, A) array")
        for name in cls.extra_fields:
            if name not in d:
                raise ValueError(f"`ambiguity.{name}` is missing, expected {cls._field_doc(name)}")
        kw = {name: d[name] for name in cls.extra_fields}
        return cls(d["radius"], support_only=d.get("support_only", False), **kw)

    @classmethod
    def _field_doc(cls, name: str) -> str:
        return f"the {name} of a {cls.__name__}"

    def digest_bytes(self) -> bytes:
        """The bytes :meth:`rcmdp_lp.RCMDP.digest` hashes for the set: kind, flag, then every array."""
        out = json.dumps({"kind": self.kind, "support_only": self.support_only}, sort_keys=True).encode()
        out += _array_bytes(self.radius)
        for name in self.extra_fields:
            out += _array_bytes(getattr(self, name))
        return out

    def describe(self) -> str:
        """One line for the command line, e.g. ``"l1 ball, radius 0.1, support only"``."""
        r = self.radius
        rad = f"radius {float(r)!r}" if r.ndim == 0 else f"radius in [{float(r.min())!r}, {float(r.max())!r}]"
        extra = ", support only" if self.support_only else ""
        return f"{self.kind} ball, {rad}{extra}"

    def _key(self) -> tuple:
        return (type(self), self.digest_bytes())

    def __eq__(self, other: object) -> bool:
        return isinstance(other, AmbiguitySet) and self._key() == other._key()

    def __hash__(self) -> int:
        return hash(self._key())

    def __repr__(self) -> str:
        r = self.radius.item() if self.radius.ndim == 0 else f"<array {self.radius.shape}>"
        return f"{type(self).__name__}(radius={r}, support_only={self.support_only})"


# ---------------------------------------------------------------------------
# the registry
# ---------------------------------------------------------------------------
_REGISTRY: dict[str, type[AmbiguitySet]] = {}


def register(cls: type[AmbiguitySet]) -> type[AmbiguitySet]:
    """Make ``cls`` known to :func:`ambiguity_from_dict` (model files, the CLI) under ``cls.kind``.

    Raises ``ValueError`` if ``cls`` is not a concrete :class:`AmbiguitySet`
    subclass, declares an unknown ``rectangularity``, or its ``kind`` is taken
    by another class. Returns ``cls`` (usable as a decorator).
    """
    if not (isinstance(cls, type) and issubclass(cls, AmbiguitySet)) or getattr(cls, "__abstractmethods__", None):
        raise ValueError(f"`cls` must be a concrete AmbiguitySet subclass, got {cls!r}")
    if cls.rectangularity not in RECTANGULARITIES:
        raise ValueError(f"`{cls.__name__}.rectangularity` must be one of {RECTANGULARITIES}, "
                         f"got {cls.rectangularity!r}")
    if cls.exact_csr:
        missing = [m for m in ("exact_rows_csr", "verify_row_values_csr", "verify_outside_csr")
                   if getattr(cls, m) is getattr(AmbiguitySet, m)]
        if missing:
            raise ValueError(f"`{cls.__name__}.exact_csr` is True but it does not implement {', '.join(missing)} "
                             "(the builder's and the verifier's sides of sparse certificates)")
    old = _REGISTRY.get(cls.kind)
    if old is not None and old is not cls:
        raise ValueError(f"kind {cls.kind!r} is already registered by {old.__name__}")
    _REGISTRY[cls.kind] = cls
    return cls


def unregister(kind: str) -> None:
    """Forget the set registered under ``kind`` (tests register toy sets and remove them)."""
    _REGISTRY.pop(kind, None)


def registered() -> dict[str, type[AmbiguitySet]]:
    """A copy of the registry: ``{kind: class}``."""
    return dict(_REGISTRY)


def expected_sets() -> str:
    """The registered classes for error messages: ``"L1Ball, LInfBall or WeightedL1Ball"``."""
    names = [cls.__name__ for cls in _REGISTRY.values()]
    return names[0] if len(names) == 1 else ", ".join(names[:-1]) + " or " + names[-1]


def check_ambiguity(amb: Any, name: str = "ambiguity") -> AmbiguitySet:
    """``ValueError`` unless ``amb`` is an :class:`AmbiguitySet` instance (entry points call it once)."""
    if not isinstance(amb, AmbiguitySet):
        raise ValueError(f"`{name}` must be an {expected_sets()}, got {type(amb).__name__}")
    return amb


def ambiguity_from_dict(d: dict[str, Any]) -> AmbiguitySet:
    """Inverse of :meth:`AmbiguitySet.to_dict`: the registered class of ``d["kind"]``, strict keys."""
    if not isinstance(d, dict) or not isinstance(d.get("kind"), str) or d.get("kind") not in _REGISTRY:
        kinds = ", ".join(repr(k) for k in _REGISTRY)
        got = d.get("kind") if isinstance(d, dict) else type(d).__name__
        raise ValueError(f"`ambiguity.kind` must be one of {kinds}, got {got!r}")
    return _REGISTRY[d["kind"]].from_dict(d)
