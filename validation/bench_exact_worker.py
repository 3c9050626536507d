"""The exact pass's second process, side by side (``reference_optimum(exact_worker=False)`` against the default).

On the study's data (:func:`rcmdp_pg.study.study_data`, seed 0): the inventory (``S = 20``, ``A = 20``) at
60 s and 120 s and Garnet (``S = 20``, ``A = 4``) at 120 s, each time limit run without the worker and
then with the default (``None``: a second process from 5 s of search on, on a machine with two or more
cores), back to back in one run. Each line gives the bracket, the relative gap ``(upper - lower) /
|upper|``, how the lower end was checked, the boxes, the wall time (search, exact pass and certification;
``check`` is not timed) and the exact pass's work (``checks`` computed by the search's process,
``from_worker`` taken from the second one).

Run: ``python validation/bench_exact_worker.py [--limits 60 120] [--domains inventory garnet]
[--default-only]``; prints to stdout (results: ``validation/results/bench_exact_worker.txt``).
``--default-only`` runs the default alone (for long time limits, whose side without the worker is
already measured); ``--time-check`` times ``Reference.check`` of each result without and then with its
second process (``exact_worker=False`` / ``None``), back to back.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

from rcmdp_lp import _bnb, reference_optimum


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--limits", type=float, nargs="+", default=None)
    ap.add_argument("--domains", nargs="+", default=["inventory", "garnet"])
    ap.add_argument("--default-only", action="store_true", help="the default (exact_worker=None) alone")
    ap.add_argument("--time-check", action="store_true",
                    help="also time Reference.check of each result without and with the second process")
    args = ap.parse_args()
    from rcmdp_pg.study import StudyConfig, study_data

    print(f"# bench_exact_worker.py on {platform.machine()} / {os.cpu_count()} cores; load {os.getloadavg()[0]:.1f}",
          flush=True)
    for name in args.domains:
        _, _, m, _, _ = study_data(StudyConfig(domain=name))
        limits = args.limits or ([60.0, 120.0] if name == "inventory" else [120.0])
        for T in limits:
            for worker in ((None,) if args.default_only else (False, None)):
                t = time.perf_counter()
                r = reference_optimum(m, time_limit=T, exact_worker=worker)
                wall = time.perf_counter() - t
                st = dict(_bnb._last_exact_pass)
                if args.time_check:
                    times = {}
                    for cw in (False, None):
                        t = time.perf_counter()
                        times[cw] = (r.check(m, exact_worker=cw), time.perf_counter() - t)
                    ok = times[False][0] and times[None][0]
                    checked = (f"check {ok} (without the second process {times[False][1]:.1f} s, with it "
                               f"{times[None][1]:.1f} s: ratio {times[None][1] / times[False][1]:.2f})")
                else:
                    checked = f"check {r.check(m)}"
                certs = 0 if r.lower_proof is None else int(r.lower_proof.cert_node.shape[0])
                print(f"{name} T={T:g} exact_worker={worker}: [{r.lower:.5f}, {r.upper:.5f}] relative gap "
                      f"{100 * r.gap / abs(r.upper):.3f}%, {r.lower_check}, {r.boxes} boxes, {wall:.0f} s wall; "
                      f"exact pass: {st.get('checks', 0)} computed, {st.get('from_worker', 0)} from the worker; "
                      f"{certs} certificates kept; {checked}; load {os.getloadavg()[0]:.1f}", flush=True)


if __name__ == "__main__":
    main()
