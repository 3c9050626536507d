"""The reference bracket over a long run (issue 10): how the float lower end rises, and what the exact pass keeps.

``reference_optimum(model, time_limit=T)`` on a study model (``rcmdp_pg.study.study_data``, seed 0), with the
float bracket printed about every 60 s from the search's progress reports, then the final (certified) bracket
and how its lower end was checked (``lower_check``). At the end the exact pass replays the search tree best
first on exact bounds within ``exact_time`` (default ``max(10, T / 4)``; an optional third argument): it
returns ``"exact-bnb"`` when it reaches every leaf and otherwise the best bound it proved
(``"exact-partial"``; docs/reference.md). The last lines give the float lower end when the search stopped,
the seconds after it (the exact pass and the certification) and the peak RSS.

Run: ``python validation/study_reference_long.py garnet 1800 [exact_time]``; results in
``validation/results/study_reference_long_garnet.txt``.
"""
import os
import resource
import sys
import time

from rcmdp_lp import reference_optimum
from rcmdp_pg.study import StudyConfig, study_data

_, _, m, _, _ = study_data(StudyConfig(domain=sys.argv[1]))
T = float(sys.argv[2])
exact_time = float(sys.argv[3]) if len(sys.argv) > 3 else None
last = [0.0]
seen = []


def prog(p):
    seen.append(p)
    if p.seconds - last[0] >= 60:
        last[0] = p.seconds
        print(f"{p.seconds:7.0f} s: [{p.lower:.6f}, {p.upper:.6f}] gap {(p.upper-p.lower)/abs(p.upper):.3%} "
              f"boxes {p.boxes} open {p.open_boxes} load {os.getloadavg()[0]:.2f}", flush=True)


t = time.time()
r = reference_optimum(m, time_limit=T, progress=prog, progress_every=5.0, exact_time=exact_time)
total = time.time() - t
search = [p for p in seen[:-1] if p.seconds <= T + 5.0]  # the reports of the search (the last one is the result)
if search:
    p = search[-1]
    print(f"search stopped near {p.seconds:.0f} s: float lower end {p.lower:.6f}, {p.boxes} boxes, {p.open_boxes} open")
print(f"final {total:.0f} s ({total - T:.0f} s after the search's time limit): "
      f"[{r.lower:.6f}, {r.upper:.6f}] gap {r.gap/abs(r.upper):.3%} lower_check {r.lower_check} "
      f"upper_source {r.upper_source} status {r.status} exact_time {exact_time or max(10.0, T / 4):.0f} s; "
      f"peak RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB", flush=True)
