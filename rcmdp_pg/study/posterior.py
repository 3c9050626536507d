"""Plausible models for the robustness tests: the Dirichlet posterior of the counts."""

from __future__ import annotations

from typing import Any

import numpy as np

from rcmdp_lp._validation import as_rng

from ._common import _posint, _real

__all__ = ["posterior_transitions"]


def posterior_transitions(counts: Any, *, prior: float, models: int, rng: Any = None) -> np.ndarray:
    """Plausible transition models from the posterior ``Dirichlet(counts[s, a] + prior)`` of every row.

    Parameters
    ----------
    counts : array_like, shape (S, A, S)
        Observed next-state counts (non-negative).
    prior : float
        Pseudo-count added to every entry (> 0).
    models : int
        Number of models drawn.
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
    gen = as_rng(rng)
    X = gen.standard_gamma(np.broadcast_to(cnt + prior, (M,) + cnt.shape))
    X /= X.sum(axis=-1, keepdims=True)
    return X
