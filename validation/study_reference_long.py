"""The reference bracket over a long run (issue 10): how the float lower end rises, and what the exact pass keeps.

``reference_optimum(model, time_limit=T)`` on a study model (``rcmdp_pg.study.study_data``, seed 0), with the
float bracket printed about every 60 s from the search's progress reports, then the final (certified) bracket
and how its lower end was checked (``lower_check``). At the end the exact pass must re-derive every leaf
(open and closed) and re-prove every pruned box within ``exact_time`` (default ``max(10, T / 4)``); when its
own timing projects past that budget it falls back to the exact root bound (docs/reference.md).

Run: ``python validation/study_reference_long.py garnet 1800``; results in
``validation/results/study_reference_long_garnet.txt``.
"""
import time, sys, os
from rcmdp_pg.study import StudyConfig, study_data
from rcmdp_lp import reference_optimum
_, _, m, _, _ = study_data(StudyConfig(domain=sys.argv[1]))
T = float(sys.argv[2])
last = [0.0]
def prog(p):
    if p.seconds - last[0] >= 60:
        last[0] = p.seconds
        print(f"{p.seconds:7.0f} s: [{p.lower:.6f}, {p.upper:.6f}] gap {(p.upper-p.lower)/abs(p.upper):.3%} boxes {p.boxes} open {p.open_boxes} load {os.getloadavg()[0]:.2f}", flush=True)
t = time.time()
r = reference_optimum(m, time_limit=T, progress=prog, progress_every=5.0)
print(f"final {time.time()-t:.0f} s: [{r.lower:.6f}, {r.upper:.6f}] gap {r.gap/abs(r.upper):.3%} lower_check {r.lower_check} upper_source {r.upper_source} status {r.status}", flush=True)
