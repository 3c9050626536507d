"""Which states the two-kernel McCormick bound needs narrow on Garnet, and what the search does with it (issue 10).

On the study's Garnet model (``S = 20``, ``A = 4``, ``rcmdp_pg.study.study_data``) with ``pi*`` the epigraph
solver's policy and the kernels of the search (``pi*``'s two worst cases,
:func:`rcmdp_lp._bnb_mccormick.reference_kernels`), the float bounds of boxes around ``pi*``:

(a) ``|pi - pi*| <= w`` in every state: the McCormick bound against the best shared Lagrangian bound;
(b) the same box at ``w = 0.03`` with one state left at ``[0, 1]``: which states the McCormick bound needs
    narrow;
(c) narrow (``w``) only in the states (b) shows matter, ``[0, 1]`` in the others;
(d) with ``--search T``: ``reference_optimum`` for ``T`` seconds with ``mccormick=True`` and with the default
    switch (``None``), ``pi*`` given as a candidate, side by side in one run: where the lower end gets.

The goal for the lower end is the value ``L`` with ``vhat(pi*) = L + 0.5% |L|`` (5.61737).

Run: ``python validation/study_mccormick_states.py [--search 120]``; prints to stdout (results:
``validation/results/study_mccormick_states.txt``).
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from rcmdp_lp import reference_optimum
from rcmdp_lp._bnb_mccormick import mccormick_box, reference_kernels
from rcmdp_lp._epigraph import epigraph_solve
from rcmdp_lp._mdp import full_box, occupancy, robust_values
from rcmdp_lp._reference import _Lagrangian, default_lam_max


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--search", type=float, default=0.0, metavar="T", help="also run the search for T seconds")
    args = ap.parse_args()
    from rcmdp_pg.study import StudyConfig, study_data

    _, _, m, _, _ = study_data(StudyConfig(domain="garnet"))
    print(f"garnet: S={m.S}, A={m.A}, gamma={m.gamma}, d0={m.budget:.6g}; load {os.getloadavg()[0]:.1f}", flush=True)
    pi = epigraph_solve(m, rng=0, time_limit=60.0, certify=False).policy
    vc, Kc = robust_values(m, m.costs, pi)
    V = float(m.initial @ vc)
    goal = V / 1.005 if V > 0 else V * 1.005  # vhat(pi*) within 0.5% of the lower end
    occ = occupancy(m, Kc, pi)
    mixed = [s for s in range(m.S) if np.sum(pi[s] > 1e-6) > 1]
    print(f"pi*: vhat {V:.6f}, goal for the lower end {goal:.5f}; randomised in states {mixed}; "
          f"state occupancy (cost's kernel) {np.round(occ, 3).tolist()}", flush=True)
    kern = reference_kernels(m, pi)
    lo0, hi0 = full_box(m.S, m.A)
    lmax, _, _ = default_lam_max(m, lo0, hi0)

    def bounds(free, w):
        lo, hi = np.clip(pi - w, 0, 1), np.clip(pi + w, 0, 1)
        lo[free], hi[free] = 0.0, 1.0
        mc = mccormick_box(m, lo, hi, kern).bound
        sh = _Lagrangian(m, lo, hi).grid_search(lmax, 15, 20, 1e-10 * (1 + lmax)).bound
        return mc, sh

    for w in (1.0, 0.5, 0.3, 0.2, 0.1, 0.07, 0.05, 0.03):
        mc, sh = bounds([], w)
        print(f"(a) w = {w:g}: McCormick {mc:.5f}, shared {sh:.5f}{'   (McCormick >= goal)' if mc >= goal else ''}",
              flush=True)
    single = {s: bounds([s], 0.03)[0] for s in range(m.S)}
    print("(b) w = 0.03, state s left at [0, 1]: McCormick " +
          ", ".join(f"{s}: {b:.4f}" for s, b in single.items()), flush=True)
    ref = bounds([], 0.03)[0]
    keep = [s for s, b in single.items() if b < ref - 0.0015]
    free = [s for s in range(m.S) if s not in keep]
    print(f"(b) states whose freeing costs more than 0.0015: {keep}", flush=True)
    for w in (0.1, 0.07, 0.05, 0.03):
        mc, sh = bounds(free, w)
        print(f"(c) narrow only in {keep}, w = {w:g}: McCormick {mc:.5f}, shared {sh:.5f}"
              f"{'   (McCormick >= goal)' if mc >= goal else ''}", flush=True)
    if args.search > 0:
        for mc in (True, None):
            t = time.perf_counter()
            r = reference_optimum(m, time_limit=args.search, mccormick=mc, candidates=[pi])
            print(f"(d) mccormick={mc}, {args.search:g} s: [{r.lower:.5f}, {r.upper:.5f}], relative gap "
                  f"{100 * r.gap / abs(r.upper):.3f}%, {r.boxes} boxes ({r.open_boxes} open), {r.method}, "
                  f"{r.lower_check}, {time.perf_counter() - t:.0f} s wall; load {os.getloadavg()[0]:.1f}", flush=True)


if __name__ == "__main__":
    main()
