"""CRAAM (C++ driver) and rcmdp_lp (Python) timed side by side, interleaved, same instances.

usage: python validation/craam/side_by_side.py [--rounds 3] [--insts dense200,dense1000,sparse5000]

For round in 1..R, for each instance: CRAAM driver with OMP_NUM_THREADS=1, then =2, then the
Python worker (OMP/OPENBLAS/MKL_NUM_THREADS=1; bench_scale's L1Ball(psi); for sparse5000 also
L1Ball(psi, support_only=True), the problem CRAAM solves). Best time per row = min over rounds
(and over the repeats inside each subprocess). Values: max |CRAAM - Python| of the value vectors
(CRAAM's already sign-flipped to the cost convention by the driver) from the last round.
Writes /tmp/craam/results.json and /tmp/craam/results.txt; raw subprocess logs in /tmp/craam/logs/.
"""
import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(os.environ.get("CRAAM_WORK", "/tmp/craam"))  # driver, data, out, logs
OUT = HERE / "out"
LOGS = HERE / "logs"
OPS = ["bellman", "evaluate", "solve_ppi", "solve_mpi"]
PY_OP = {"bellman": "bellman", "evaluate": "evaluate", "solve_ppi": "solve", "solve_mpi": "solve"}
# repeats inside one driver call (slow operations once per round: best over the rounds)
CRAAM_REPS = {
    "dense200": {"bellman": 5, "evaluate": 5, "solve_ppi": 5, "solve_mpi": 5},
    "dense1000": {"bellman": 5, "evaluate": 1, "solve_ppi": 2, "solve_mpi": 1},
    "sparse5000": {"bellman": 5, "evaluate": 1, "solve_ppi": 1, "solve_mpi": 2},
}
PY_REPS = 5


def loadavg():
    return Path("/proc/loadavg").read_text().strip()


def parse(text):
    rows = []
    for line in text.splitlines():
        if line.startswith("RESULT "):
            d = {}
            for tok in line[7:].split(" "):
                if "=" in tok:
                    k, v = tok.split("=", 1)
                    d.setdefault(k, v)
            rows.append(d)
    return rows


def run(cmd, env_extra, log_name):
    env = dict(os.environ)
    env.update(env_extra)
    la0 = loadavg()
    t0 = time.time()
    p = subprocess.run(cmd, env=env, capture_output=True, text=True)
    wall = time.time() - t0
    la1 = loadavg()
    (LOGS / log_name).write_text(f"# {' '.join(cmd)}\n# env {env_extra}\n# load before {la0}\n"
                                 f"# load after {la1}\n# wall {wall:.1f}s rc {p.returncode}\n"
                                 + p.stdout + "\n# stderr\n" + p.stderr)
    if p.returncode != 0:
        print(f"FAILED {cmd}: rc={p.returncode}\n{p.stderr[-2000:]}", flush=True)
    return parse(p.stdout), la0, la1, wall


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--insts", default="dense200,dense1000,sparse5000")
    a = ap.parse_args()
    insts = a.insts.split(",")
    LOGS.mkdir(exist_ok=True)
    OUT.mkdir(exist_ok=True)
    py_env = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    record = {"load_start": loadavg(), "t_start": time.strftime("%Y-%m-%d %H:%M:%S"), "runs": []}
    print("load before:", record["load_start"], flush=True)
    for rnd in range(1, a.rounds + 1):
        for inst in insts:
            for th in (1, 2):
                groups = {}
                for op, n in CRAAM_REPS[inst].items():
                    groups.setdefault(n, []).append(op)
                for n, ops in sorted(groups.items(), reverse=True):
                    cmd = [str(HERE / "driver"), str(HERE / "data" / inst), str(n), ",".join(ops)]
                    rows, la0, la1, wall = run(cmd, {"OMP_NUM_THREADS": str(th), "OMP_PROC_BIND": "false"},
                                               f"r{rnd}_{inst}_craam_t{th}_n{n}.log")
                    for d in rows:
                        record["runs"].append(dict(impl="craam", round=rnd, inst=inst, threads=th, reps=n,
                                                   op=d["op"], t=float(d["best_s"]), checksum=float(d["checksum"]),
                                                   iterations=d.get("iterations"), residual=d.get("residual"),
                                                   load_before=la0, load_after=la1))
                        print(f"r{rnd} craam {inst} t{th} {d['op']}: {float(d['best_s']):.4g}s "
                              f"(load {la0.split()[0]}->{la1.split()[0]})", flush=True)
            variants = [False, True] if inst.startswith("sparse") else [False]
            for so in variants:
                cmd = [sys.executable, str(Path(__file__).resolve().parent / "py_side.py"), inst, str(PY_REPS)] + (["--support-only"] if so else [])
                rows, la0, la1, wall = run(cmd, py_env, f"r{rnd}_{inst}_py{'_so' if so else ''}.log")
                for d in rows:
                    record["runs"].append(dict(impl="python", round=rnd, inst=d["inst"], threads=1, reps=PY_REPS,
                                               op=d["op"], t=float(d["best_s"]), checksum=float(d["checksum"]),
                                               iterations=d.get("iterations"), residual=d.get("residual"),
                                               load_before=la0, load_after=la1))
                    print(f"r{rnd} python {d['inst']} {d['op']}: {float(d['best_s']):.4g}s "
                          f"(load {la0.split()[0]}->{la1.split()[0]})", flush=True)
    record["load_end"] = loadavg()
    record["t_end"] = time.strftime("%Y-%m-%d %H:%M:%S")
    print("load after:", record["load_end"], flush=True)

    # ---- summary
    def best(impl, inst, op, th):
        ts = [r["t"] for r in record["runs"] if r["impl"] == impl and r["inst"] == inst and r["op"] == op
              and r["threads"] == th]
        return min(ts) if ts else float("nan")

    def info(impl, inst, op, th):
        rs = [r for r in record["runs"] if r["impl"] == impl and r["inst"] == inst and r["op"] == op
              and r["threads"] == th]
        return rs[-1] if rs else {}

    def maxdiff(inst, op, th, py_tag):
        c = OUT / f"craam_{inst}_{op}_t{th}.f64"
        p = OUT / f"py_{py_tag}_{PY_OP[op]}.f64"
        if not (c.exists() and p.exists()):
            return float("nan")
        return float(np.abs(np.fromfile(c) - np.fromfile(p)).max())

    table = []
    for inst in insts:
        same_py = inst + "_so" if inst.startswith("sparse") else inst
        for op in OPS:
            row = dict(inst=inst, op=op, craam_t1=best("craam", inst, op, 1), craam_t2=best("craam", inst, op, 2),
                       py_same=best("python", same_py, PY_OP[op], 1), py_same_tag=same_py,
                       diff_t1=maxdiff(inst, op, 1, same_py), diff_t2=maxdiff(inst, op, 2, same_py),
                       craam_iter=info("craam", inst, op, 1).get("iterations"),
                       craam_res=info("craam", inst, op, 1).get("residual"),
                       py_iter=info("python", same_py, PY_OP[op], 1).get("iterations"))
            if inst.startswith("sparse"):
                row["py_bench"] = best("python", inst, PY_OP[op], 1)
                row["diff_vs_bench"] = maxdiff(inst, op, 1, inst)
            row["ratio_t1"] = row["py_same"] / row["craam_t1"]
            row["ratio_t2"] = row["py_same"] / row["craam_t2"]
            table.append(row)
    record["table"] = table
    (HERE / "results.json").write_text(json.dumps(record, indent=1))

    lines = [f"load before {record['load_start']}  after {record['load_end']}  ({record['t_start']} .. {record['t_end']})",
             f"{'instance':11s} {'operation':10s} {'CRAAM 1t':>10s} {'CRAAM 2t':>10s} {'python':>10s} "
             f"{'py/C 1t':>8s} {'py/C 2t':>8s} {'max|dv| 1t':>11s} {'max|dv| 2t':>11s}  python problem"]
    for r in table:
        lines.append(f"{r['inst']:11s} {r['op']:10s} {r['craam_t1']:10.4g} {r['craam_t2']:10.4g} {r['py_same']:10.4g} "
                     f"{r['ratio_t1']:8.3g} {r['ratio_t2']:8.3g} {r['diff_t1']:11.2e} {r['diff_t2']:11.2e}  "
                     f"{r['py_same_tag']}")
    lines.append("")
    lines.append("sparse5000 with bench_scale's own L1Ball(psi) (support_only=False: NOT the problem CRAAM solves):")
    for r in table:
        if "py_bench" in r:
            lines.append(f"  {r['op']:10s} python {r['py_bench']:10.4g}s  py/CRAAM(1t) {r['py_bench'] / r['craam_t1']:8.3g}"
                         f"  max|dv| vs CRAAM {r['diff_vs_bench']:.3e}")
    lines.append("")
    lines.append("iterations (CRAAM 1t, last round) / residual; python iterations:")
    for r in table:
        lines.append(f"  {r['inst']:11s} {r['op']:10s} craam it={r['craam_iter']} res={r['craam_res']}  python it={r['py_iter']}")
    (HERE / "results.txt").write_text("\n".join(lines) + "\n")
    print("\n".join(lines), flush=True)


if __name__ == "__main__":
    main()
