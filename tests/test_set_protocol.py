"""The ambiguity-set protocol (docs/sets.md, "The set protocol").

Every registered set is checked against independent routes: its compiled
rows against its numpy rows and the cvxpy LP, its exact builder rows
against its exact verifier values (exactly, in rationals), its JSON against
a round trip with strict keys, and the model digest against every
parameter. A toy set, :class:`BoxSet`, is defined and registered here, in
one class, and run through worst_case, robust_evaluate, certify and verify.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from fractions import Fraction
from typing import Any, ClassVar

import numpy as np
import pytest
from hypothesis import given, strategies as st

import rcmdp_lp as r
from rcmdp_lp import sets
from rcmdp_lp._certify import _Exact
from rcmdp_lp._exact import QA, RowQ
from rcmdp_lp._verify import _floats
from rcmdp_lp._validation import as_float_array
from rcmdp_lp.sets.base import _readonly
from strategies import ambiguity_sets, policies, prob_rows, rcmdps, value_vectors


# ---------------------------------------------------------------------------
# the toy set: one class, one registration line
# ---------------------------------------------------------------------------
@dataclass(frozen=True, eq=False, repr=False)
class BoxSet(sets.AmbiguitySet):
    """``{p in simplex : |p_i - pbar_i| <= radius * widths_i}``: per-entry bounds around ``pbar``.

    The L-infinity greedy generalised: start from ``lo = max(pbar - h, 0)``
    and fill ``1 - sum(lo)`` in decreasing order of ``v``, each entry up to
    ``hi = min(pbar + h, 1)``, ``h = radius * widths``.
    """

    widths: Any = field(default=None)
    kind: ClassVar[str] = "test_box"
    extra_fields: ClassVar[tuple[str, ...]] = ("widths",)

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.widths is None:
            raise ValueError("`widths` is required for BoxSet")
        object.__setattr__(self, "widths", _readonly(as_float_array(self.widths, "widths", positive=True)))

    def validate(self, S, A):
        super().validate(S, A)
        if self.widths.shape != (S, A, S):
            raise ValueError(f"`widths` must have shape ({S}, {A}, {S}), got shape {self.widths.shape}")

    def weights_for(self, shape):
        return np.broadcast_to(self.widths, shape)

    def row_weights(self, shape):
        return np.ascontiguousarray(self.weights_for(tuple(shape))).reshape(-1, shape[-1])

    def norm(self, diff):
        return (np.abs(diff) / self.weights_for(diff.shape)).max(axis=-1)

    def _bounds(self, P, psi, W):
        h = psi[:, None] * W
        lo = np.maximum(P - h, 0.0)
        hi = np.minimum(P + h, 1.0)
        if self.support_only:
            hi = np.where(P > 0, hi, 0.0)
        return lo, hi

    # float: a vectorised fill ("fast") and a row-by-row loop ("numpy")
    def worst_rows(self, P, v, psi, W, method="fast"):
        lo, hi = self._bounds(P, psi, W)
        rest = np.clip(1.0 - lo.sum(axis=1), 0.0, None)
        order = np.argsort(v, kind="stable")[::-1]
        if method == "fast":
            G = (hi - lo)[:, order]
            C = np.cumsum(G, axis=1)
            add = np.minimum(C, rest[:, None]) - np.minimum(C - G, rest[:, None])
            p = lo.copy()
            p[:, order] += np.clip(add, 0.0, None)
        else:
            p = lo.copy()
            for k in range(P.shape[0]):
                left = rest[k]
                for i in order:
                    give = min(hi[k, i] - lo[k, i], left)
                    p[k, i] += give
                    left -= give
        return p, p @ v

    def lp_cap(self, W, R):
        return 1.0 / W.min(axis=1)

    def lp_constraints(self, cp, p, P, psi, W):
        return [cp.abs(p - P) <= psi[:, None] * W]

    def lp_dual_constraints(self, cp, z, alpha, diff, P, psi, W):
        lo, hi = self._bounds(P, psi, W)
        y = cp.Variable(P.shape, nonneg=True)
        return [y >= diff,
                z >= alpha + cp.sum(cp.multiply(lo, diff), axis=1) + cp.sum(cp.multiply(hi - lo, y), axis=1)]

    # exact, builder: the same fill on Fractions
    def _exact_fill(self, X, order):
        R, S = X.NP.shape
        N = np.empty((R, S), dtype=object)
        D = np.empty(R, dtype=object)
        for k in range(R):
            tot = int(X.NP[k].sum())
            pb = [Fraction(int(x), tot) for x in X.NP[k]]
            h = [Fraction(int(X.psi.N[k]), X.psi.D) * Fraction(int(w), X.W.D) for w in X.W.N[k]]
            lo = [max(a - b, Fraction(0)) for a, b in zip(pb, h)]
            hi = [min(a + b, Fraction(1)) if (a > 0 or not self.support_only) else Fraction(0) for a, b in zip(pb, h)]
            row, left = list(lo), 1 - sum(lo)
            for i in order[::-1]:
                give = min(hi[i] - lo[i], left)
                row[i] += give
                left -= give
            L = math.lcm(*[x.denominator for x in row])
            N[k] = [x.numerator * (L // x.denominator) for x in row]
            D[k] = int(L)
        return RowQ(N, D)

    def exact_rows(self, X, v, vq):
        return self._exact_fill(X, np.argsort(vq.N, kind="stable")), None

    def exact_bound_and_kernel(self, X, v, vq):
        K = self._exact_fill(X, np.argsort(v, kind="stable"))
        return K.dot(vq), K, None

    # exact, verifier: the dual min over alpha in {u_i} (independent of the fill)
    def verify_row_values(self, NP, Npsi, Dpsi, Nu, Du, lam, S, A):
        NW, DW = _floats(np.ascontiguousarray(self.widths).reshape(S * A, S))
        u = [Fraction(int(x), Du) for x in Nu]
        num = np.empty(S * A, dtype=object)
        den = np.empty(S * A, dtype=object)
        for k in range(S * A):
            mass = int(NP[k].sum())
            best = None
            for alpha in u:
                g = alpha
                for i in range(S):
                    pb = Fraction(int(NP[k, i]), mass)
                    h = Fraction(int(Npsi[k]), Dpsi) * Fraction(int(NW[k, i]), DW)
                    lo = max(pb - h, Fraction(0))
                    hi = Fraction(0) if (self.support_only and pb == 0) else min(pb + h, Fraction(1))
                    g += lo * (u[i] - alpha) + (hi - lo) * max(u[i] - alpha, Fraction(0))
                best = g if best is None or g < best else best
            num[k], den[k] = best.numerator, best.denominator
        return num, den, 1

    def verify_sizes(self, dev, unit, S, A):
        NW, DW = _floats(np.ascontiguousarray(self.widths).reshape(S * A, S))
        size = np.empty(S * A, dtype=object)
        out = np.empty(S * A, dtype=object)
        for k in range(S * A):
            m = max(Fraction(int(dev[k, i]) * DW, int(unit[k]) * int(NW[k, i])) for i in range(S))
            size[k], out[k] = m.numerator, m.denominator
        return size, out


@pytest.fixture(scope="module", autouse=True)
def box_registered():
    sets.register(BoxSet)  # the one registration line
    yield
    sets.unregister(BoxSet.kind)


def box(S, A, rng, radius=None, support_only=False):
    rad = rng.choice([0.0, 0.05, 0.2, 1.5], size=(S, A)) if radius is None else radius
    return BoxSet(rad, widths=rng.uniform(0.3, 3.0, size=(S, A, S)), support_only=support_only)


@st.composite
def any_set(draw, S, A):
    """A registered set: the shipped three (strategies.ambiguity_sets) or the toy box."""
    if draw(st.booleans()):
        return draw(ambiguity_sets(S, A))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    return box(S, A, rng, support_only=draw(st.booleans()))


@st.composite
def row_problems(draw, max_S=6, max_A=3):
    S = draw(st.integers(2, max_S))
    A = draw(st.integers(1, max_A))
    P = draw(prob_rows((S, A, S)))
    v = draw(value_vectors(S))
    amb = draw(any_set(S, A))
    return P, v, amb


# ---------------------------------------------------------------------------
# the protocol, for every registered set
# ---------------------------------------------------------------------------
def test_registry_holds_the_shipped_sets_and_declares_support():
    reg = sets.registered()
    for cls in (r.L1Ball, r.LInfBall, r.WeightedL1Ball, BoxSet):
        assert reg[cls.kind] is cls
        assert cls.rectangularity in sets.RECTANGULARITIES
    got = {k: c.rectangularity for k, c in reg.items() if k != BoxSet.kind}
    assert {k: got.get(k) for k in ("l1", "linf", "weighted_l1", "srect_l1", "scenario")} == {
        "l1": "sa", "linf": "sa", "weighted_l1": "sa", "srect_l1": "s", "scenario": "none"}
    with pytest.raises(ValueError, match=r"kind 'l1' is already registered by L1Ball"):
        sets.register(type("Other", (r.L1Ball,), {}))
    with pytest.raises(ValueError, match=r"`cls` must be a concrete AmbiguitySet subclass"):
        sets.register(sets.AmbiguitySet)


@given(row_problems())
def test_fast_numpy_and_lp_rows_agree(problem):
    P, v, amb = problem
    scale = max(1.0, float(np.max(np.abs(v))))
    vals = {}
    for method in ("fast", "numpy", "lp"):
        p, val = r.worst_case(P, v, amb, method=method)
        assert amb.contains(p, P, tol=1e-7).all(), method
        np.testing.assert_allclose(p @ v, val, rtol=0, atol=1e-12 * scale)
        vals[method] = val
    np.testing.assert_allclose(vals["fast"], vals["numpy"], rtol=0, atol=1e-9 * scale)
    np.testing.assert_allclose(vals["fast"], vals["lp"], rtol=0, atol=1e-7 * scale)


@given(rcmdps(max_S=4, max_A=2), st.data())
def test_exact_builder_rows_equal_verifier_values(model, data):
    """The builder's exact maximising rows and the verifier's exact row values agree exactly."""
    amb = data.draw(st.one_of(st.just(model.ambiguity), any_set(model.S, model.A)))
    model = model.replace(ambiguity=amb)
    S, A = model.S, model.A
    v = data.draw(value_vectors(S))
    pi = data.draw(policies(S, A))
    X = _Exact(model, pi, "cost")
    vq = QA.from_float(v)
    vfr = [Fraction(x) for x in v.tolist()]
    K, extra = amb.exact_rows(X, vfr, vq)
    built = K.dot(vq)
    NP, _ = _floats(model.transitions.reshape(S * A, S))
    Npsi, Dpsi = _floats(np.ascontiguousarray(model.radius).reshape(-1))
    Nu, Du = _floats(v)
    lam = None
    if amb.needs_multipliers:
        lam = QA.from_fracs(list(extra))
        lam = (lam.N, lam.D)
    num, drow, dglob = amb.verify_row_values(NP, Npsi, Dpsi, Nu, Du, lam, S, A)
    checked = [Fraction(int(n), int(d) * int(dglob)) for n, d in zip(num, drow)]
    assert list(built) == checked
    # the builder's rows lie exactly in the set, by the verifier's membership test
    mass = NP.sum(axis=1)
    dev = K.N * mass[:, None] - NP * K.D[:, None]
    dev = np.where(np.asarray(dev < 0, dtype=bool), -dev, dev)
    size, unit = amb.verify_sizes(dev, K.D * mass, S, A)
    assert not np.asarray(size * Dpsi > Npsi * unit, dtype=bool).any()
    assert (np.asarray(K.N.sum(axis=1) == K.D, dtype=bool)).all()
    # and the exact rows agree with the float rows
    _, fval = r.worst_case(model.transitions, v, amb)
    np.testing.assert_allclose(np.array([float(x) for x in built]).reshape(S, A), fval, rtol=0,
                               atol=1e-9 * max(1.0, float(np.max(np.abs(v)))))


@given(st.data())
def test_json_round_trip_with_strict_keys(data):
    S, A = data.draw(st.integers(1, 4)), data.draw(st.integers(1, 3))
    amb = data.draw(any_set(S, A))
    d = json.loads(json.dumps(amb.to_dict()))
    back = sets.ambiguity_from_dict(d)
    assert type(back) is type(amb) and back == amb and back.digest_bytes() == amb.digest_bytes()
    with pytest.raises(ValueError, match=r"`ambiguity` has unknown field\(s\) 'colour'"):
        sets.ambiguity_from_dict({**d, "colour": 1})
    for key in ("radius", *type(amb).extra_fields):
        with pytest.raises(ValueError, match=rf"`ambiguity.{key}` is missing"):
            sets.ambiguity_from_dict({k: x for k, x in d.items() if k != key})
    with pytest.raises(ValueError, match=r"`ambiguity.kind` must be one of .*'test_box', got 'nope'"):
        sets.ambiguity_from_dict({**d, "kind": "nope"})


def _base_model(S, A, amb, rng):
    return r.RCMDP(transitions=rng.dirichlet(np.ones(S), size=(S, A)), costs=rng.random((S, A)),
                   constraint_costs=rng.random(S), budget=1.0, gamma=0.9, initial=np.full(S, 1.0 / S),
                   ambiguity=amb)


@pytest.mark.parametrize("make", [
    lambda S, A, rng, rad: r.L1Ball(rad),
    lambda S, A, rng, rad: r.LInfBall(rad),
    lambda S, A, rng, rad: r.WeightedL1Ball(rad, rng.uniform(0.5, 2.0, size=(S, A, S))),
    lambda S, A, rng, rad: BoxSet(rad, widths=rng.uniform(0.5, 2.0, size=(S, A, S))),
], ids=["l1", "linf", "weighted_l1", "box"])
def test_digest_changes_with_every_parameter(make):
    rng = np.random.default_rng(3)
    S, A = 3, 2
    amb = make(S, A, rng, rng.uniform(0.1, 0.5, size=(S, A)))
    m = _base_model(S, A, amb, rng)
    d0 = m.digest()
    variants = [type(amb).from_dict({**amb.to_dict(), "support_only": True})]
    rad = np.array(amb.radius)
    rad[1, 1] = np.nextafter(rad[1, 1], 1.0)
    variants.append(type(amb).from_dict({**amb.to_dict(), "radius": rad.tolist()}))
    for name in type(amb).extra_fields:
        x = np.array(getattr(amb, name))
        x[2, 0, 1] = np.nextafter(x[2, 0, 1], 10.0)
        variants.append(type(amb).from_dict({**amb.to_dict(), name: x.tolist()}))
    digests = {d0} | {m.replace(ambiguity=b).digest() for b in variants}
    assert len(digests) == 1 + len(variants)
    # the same numbers under another kind are another model
    other = r.LInfBall(amb.radius) if not isinstance(amb, r.LInfBall) else r.L1Ball(amb.radius)
    assert m.replace(ambiguity=other).digest() != d0


@pytest.mark.parametrize("amb, digest", [
    (r.L1Ball(0.5), "df7b08f08642eaaf263df16080444df7238b7ce6e2a3e781627db847457f2716"),
    (r.LInfBall([[0.1, 0.2], [0.3, 0.4]], support_only=True),
     "b4565cb9914328a3d5529d55b6544d7deafa4032fe97ab2a49fd838de4b2f11b"),
    (r.WeightedL1Ball(0.25, np.arange(1.0, 9.0).reshape(2, 2, 2)),
     "a07fb80f6ef532ca0294a88f06eb5ad1c7bc9767986588039c21ffeb904f333d"),
])
def test_digest_of_shipped_sets_is_unchanged(amb, digest):
    """Model digests are those computed by the code before the protocol (commit 9c7c242), so saved
    models and certificates keep their digests."""
    m = r.RCMDP(transitions=np.full((2, 2, 2), 0.5), costs=[[0, 1], [1, 0]], constraint_costs=[0, 1], budget=1.0,
                gamma=0.5, initial=[1, 0], ambiguity=amb)
    assert m.digest() == digest


def test_describe_and_rectangularity_checks():
    assert r.L1Ball(0.1, support_only=True).describe() == "l1 ball, radius 0.1, support only"
    assert r.LInfBall([[0.1, 0.3]]).describe() == "linf ball, radius in [0.1, 0.3]"

    @dataclass(frozen=True, eq=False, repr=False)
    class Joint(BoxSet):
        kind: ClassVar[str] = "test_joint"
        rectangularity: ClassVar[str] = "s"

    amb = Joint(0.1, widths=np.ones((2, 1, 2)))
    m = _base_model(2, 1, amb, np.random.default_rng(0))
    with pytest.raises(ValueError, match=r"worst_case needs an sa-rectangular ambiguity set, got Joint"):
        r.worst_case(np.array([0.5, 0.5]), np.zeros(2), amb)
    with pytest.raises(ValueError, match=r"robust_evaluate needs an sa-rectangular ambiguity set"):
        r.robust_evaluate(m, [[1.0], [1.0]])
    with pytest.raises(ValueError, match=r"certify needs an sa-rectangular ambiguity set"):
        r.certify(m, [[1.0], [1.0]])


# ---------------------------------------------------------------------------
# the toy set through the public functions
# ---------------------------------------------------------------------------
def test_box_with_unit_widths_is_the_linf_ball():
    """Independent route: BoxSet(psi, widths=1) and LInfBall(psi) are the same set."""
    rng = np.random.default_rng(11)
    P = rng.dirichlet(np.full(7, 0.5), size=(5, 3))
    v = rng.normal(size=7)
    psi = rng.choice([0.0, 0.03, 0.2, 1.0], size=(5, 3))
    for so in (False, True):
        _, want = r.worst_case(P, v, r.LInfBall(psi, support_only=so))
        for method in ("fast", "numpy", "lp"):
            _, got = r.worst_case(P, v, BoxSet(psi, widths=np.ones((5, 3, 7)), support_only=so), method=method)
            np.testing.assert_allclose(got, want, rtol=0, atol=1e-12 if method != "lp" else 1e-8)


@pytest.mark.parametrize("support_only", [False, True])
def test_box_through_robust_evaluate_certify_and_verify(support_only):
    rng = np.random.default_rng(5 + support_only)
    S, A = 4, 2
    P = rng.dirichlet(np.full(S, 0.7), size=(S, A))
    P[0, 0] = [0.5, 0.5, 0.0, 0.0]
    m = r.RCMDP(transitions=P, costs=rng.random((S, A)), constraint_costs=rng.random(S), budget=1.0, gamma=0.8,
                initial=np.full(S, 0.25), ambiguity=box(S, A, rng, support_only=support_only))
    pi = rng.dirichlet(np.ones(A), size=S)
    ev = {meth: r.robust_evaluate(m, pi, which="constraint", method=meth) for meth in ("pi", "vi", "lp")}
    scale = float(np.max(np.abs(ev["pi"].values)))
    for meth in ("vi", "lp"):
        np.testing.assert_allclose(ev[meth].values, ev["pi"].values, rtol=0, atol=1e-7 * scale)
    assert ev["pi"].kernel_violation <= 1e-12
    assert ev["pi"].value > r.evaluate(m, pi, which="constraint").value  # the box binds somewhere
    # a threshold inside the float bracket forces the exact route
    c0 = r.certify(m, pi)
    mid = (c0.lower + c0.upper) / 2 if c0.lower < c0.upper else c0.upper
    c = r.certify(m, pi, threshold=mid)
    assert r.verify(m, c)
    assert c.exact is not None and abs(float(c.exact) - ev["pi"].value) <= 1e-9 * scale
    assert c.verdict == ("meets" if c.exact <= mid else "violates")
    # an honest model change is caught
    other = m.replace(ambiguity=BoxSet(m.ambiguity.radius * 0.5, widths=m.ambiguity.widths,
                                       support_only=support_only))
    assert not r.verify(other, c)
    # the model file round trip goes through the registry
    back = r.RCMDP(**{**{k: getattr(m, k) for k in ("transitions", "costs", "constraint_costs", "budget", "gamma",
                                                     "initial")},
                      "ambiguity": sets.ambiguity_from_dict(json.loads(json.dumps(m.ambiguity.to_dict())))})
    assert back.digest() == m.digest()


def _exact_value(model, pi):
    """The exact robust constraint value: a threshold inside the float bracket forces the exact route."""
    c = r.certify(model, pi)
    if c.lower == c.upper:
        return c.lower
    c = r.certify(model, pi, threshold=(c.lower + c.upper) / 2)
    assert c.exact is not None and r.verify(model, c)
    return c.exact


def test_box_certificate_matches_linf_certificate_exactly():
    """Exact values of two independent set modules describing the same set coincide as rationals."""
    rng = np.random.default_rng(2)
    S, A = 3, 2
    P = rng.dirichlet(np.ones(S), size=(S, A))
    base = dict(transitions=P, costs=rng.random((S, A)), constraint_costs=rng.random(S), budget=0.5, gamma=0.7,
                initial=np.array([0.5, 0.25, 0.25]))
    m1 = r.RCMDP(**base, ambiguity=r.LInfBall(0.125))
    m2 = r.RCMDP(**base, ambiguity=BoxSet(0.125, widths=np.ones((S, A, S))))
    pi = np.full((S, A), 0.5)
    x1 = _exact_value(m1, pi)
    assert _exact_value(m2, pi) == x1
    # and the box's certificates decide both sides of that number
    assert r.certify(m2, pi, threshold=x1).verdict == "meets"
    below = r.certify(m2, pi, threshold=x1 - Fraction(1, 10**30))
    assert below.verdict == "violates" and r.verify(m2, below)
