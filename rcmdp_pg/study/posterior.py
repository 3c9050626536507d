"""Plausible models for the robustness tests: the Dirichlet posterior of the counts, and models at the edge of the set."""

from __future__ import annotations

from typing import Any

import numpy as np

from rcmdp_lp._validation import as_rng

from ._common import _posint, _real

__all__ = ["posterior_transitions", "edge_transitions"]


def posterior_transitions(counts: Any, *, prior: float, models: int, rng: Any = None) -> np.ndarray:
    """Plausible transition models from the posterior ``Dirichlet(counts[s, a] + prior)`` of every row.

    Parameters
    ----------
    counts : array_like, shape (S, A, S)
        Observed next-state counts (non-negative).
    prior : float
        Pseudo-count added to every entry (> 0).
    models : int
        Number of models drawn; ``models x S x A x S <=``
        :data:`rcmdp_pg.study.config.MAX_MODEL_STACK_ENTRIES` (2**28).
    rng : Generator, int or None

    Returns
    -------
    ndarray, shape (models, S, A, S)
        Independent rows, each on the simplex (normalised Gamma draws).

    Examples
    --------
    >>> import numpy as np
    >>> from rcmdp_pg.study import posterior_transitions
    >>> P = posterior_transitions(np.full((2, 1, 2), 50), prior=0.5, models=3, rng=0)
    >>> P.shape, bool(np.allclose(P.sum(axis=-1), 1))
    ((3, 2, 1, 2), True)
    """
    from rcmdp_lp._validation import as_float_array

    cnt = as_float_array(counts, "counts", ndim=3, nonnegative=True)
    if cnt.shape[0] != cnt.shape[2]:
        raise ValueError(f"`counts` must have shape (S, A, S), got {cnt.shape}")
    prior = _real(prior, "prior", 0.0, open_lo=True)
    M = _posint(models, "models")
    from .config import MAX_MODEL_STACK_ENTRIES

    if M * cnt.size > MAX_MODEL_STACK_ENTRIES:
        raise ValueError(f"`models` x S x A x S must be at most {MAX_MODEL_STACK_ENTRIES:,} entries, got "
                         f"{M:,} x {cnt.size:,}")
    gen = as_rng(rng)
    X = gen.standard_gamma(np.broadcast_to(cnt + prior, (M,) + cnt.shape))
    X /= X.sum(axis=-1, keepdims=True)
    return X


def edge_transitions(model: Any, policies: Any = (), *, random: int = 50, rng: Any = None) -> dict[str, np.ndarray]:
    """Models at the edge of the ambiguity set: the worst cases of given policies and random extreme points.

    ``"others"``: for every policy, its worst-case kernels for the cost and
    for the constraint (adversary policy iteration,
    ``robust_evaluate(..., method="pi").kernel``), i.e. the models another
    policy's adversary would choose. ``"random"``: ``random`` kernels
    ``argmax_{K in set} K . v`` for random value vectors ``v ~ N(0, I)``
    (``rcmdp_lp._evaluate.worst_kernel``, through the set protocol): every
    row is a maximiser of a linear function over its ambiguity set, hence a
    point of its boundary (for an L1 ball: at L1 distance exactly the radius
    from the nominal row, unless the maximiser is a vertex of the simplex
    closer than that).

    Parameters
    ----------
    model : RCMDP
        The estimated model with its ambiguity set.
    policies : sequence of array_like (S, A)
    random : int, default 50
        Number of random extreme points (0: none).
    rng : Generator, int or None

    Returns
    -------
    dict with ``"others"`` of shape ``(2 * len(policies), S, A, S)`` and
    ``"random"`` of shape ``(random, S, A, S)``.

    Examples
    --------
    >>> import numpy as np
    >>> from rcmdp_lp import domains
    >>> m = domains.river_swim().sample(50, rng=0)
    >>> e = edge_transitions(m, [np.full((m.S, m.A), 1 / m.A)], random=3, rng=0)
    >>> e["others"].shape, e["random"].shape
    ((2, 6, 2, 6), (3, 6, 2, 6))
    """
    from rcmdp_lp import RCMDP, robust_evaluate
    from rcmdp_lp._evaluate import check_policy, worst_kernel

    if not isinstance(model, RCMDP):
        raise ValueError(f"`model` must be an RCMDP, got {type(model).__name__}")
    if model.ambiguity is None:
        raise ValueError("`model` must have an ambiguity set (the edge of the set is what is sampled), got None")
    pols = [check_policy(p, model) for p in policies]
    M = 0 if isinstance(random, (int, np.integer)) and not isinstance(random, bool) and random == 0 \
        else _posint(random, "random")
    S, A = model.S, model.A
    from .config import MAX_MODEL_STACK_ENTRIES

    if (M + 2 * len(pols)) * S * A * S > MAX_MODEL_STACK_ENTRIES:
        raise ValueError(f"(`random` + 2 x policies) x S x A x S must be at most {MAX_MODEL_STACK_ENTRIES:,} "
                         f"entries, got ({M:,} + 2 x {len(pols)}) x {S * A * S:,}")
    gen = as_rng(rng)
    others = [np.asarray(robust_evaluate(model, pi, which=w, method="pi").kernel)
              for pi in pols for w in ("cost", "constraint")]
    rand = [worst_kernel(model, gen.standard_normal(S)) for _ in range(M)]
    return {"others": np.array(others).reshape(len(others), S, A, S),
            "random": np.array(rand).reshape(M, S, A, S)}
