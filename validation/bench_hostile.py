"""Hostile files: time and memory to refuse them (issue 9, section 3).

Builds, in a temporary folder, the review's attacks on our own bundled
model and runs each refusal in a fresh subprocess (``rcmdp verify`` or
``load_model``), reporting wall time, peak RSS and the exit code / error:

(a) a ~10 MB certificate whose threshold is one 5,000,000-digit p/q;
(b) ~3 MB of large-denominator evidence (distinct 1,500-digit denominators);
(c) a ~2 MB npz "zip bomb" member that inflates to 2.2 GB (its header declaring that
    shape, or a legal (5, 2, 5));
(d) an npz reference that is a FIFO (would block forever);
(e) a genuine certificate of the same model, for scale.

Seconds are measured after the imports; peak RSS is the whole process.

Usage: ``python validation/bench_hostile.py [--python PYTHON] [--timeout 120]``
(``--python`` lets the same attacks run against another checkout's interpreter/PYTHONPATH).
Writes ``validation/results/hostile.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
import zipfile
from pathlib import Path

import numpy as np

sys.set_int_max_str_digits(0)  # the attacks write huge decimal integers

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT))

import rcmdp_lp as r  # noqa: E402
from rcmdp_lp._certify import seal_of  # noqa: E402
from rcmdp_lp._io import example_paths  # noqa: E402

RUNNER = r"""
import resource, sys, time
import rcmdp_lp
from rcmdp_lp import cli
t0 = time.perf_counter()  # the refusal itself, after the imports (which cost seconds on a loaded machine)
kind, a, b = sys.argv[1], sys.argv[2], sys.argv[3]
try:
    if kind == "verify":
        code = cli.main(["verify", a, b])
        msg = ""
    else:
        rcmdp_lp.load_model(a)
        code, msg = 0, "loaded"
except Exception as exc:
    code, msg = 2, f"{type(exc).__name__}: {exc}"
rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
print(f"RESULT {code} {time.perf_counter() - t0:.3f} {rss:.0f} {msg[:160]!r}")
"""


def _reseal(d: dict) -> str:
    d["seal"] = seal_of({k: v for k, v in d.items() if k != "seal"})
    return json.dumps(d)


def build(tmp: Path) -> dict[str, tuple[str, str, str]]:
    mpath, ppath = example_paths()
    m = r.load_model(mpath)
    cert = r.certify(m, r.load_policy(ppath))
    cases: dict[str, tuple[str, str, str]] = {}
    good = tmp / "good.json"
    good.write_text(cert.to_json())
    cases["(e) genuine certificate"] = ("verify", str(mpath), str(good))

    d = json.loads(cert.to_json())
    d["threshold"], d["threshold_source"] = "1" * 5_000_000 + "/3", "given"
    d["evidence"]["w"] = [("7" * 1_000_000 + "/3") for _ in d["evidence"]["w"]]
    p = tmp / "huge_threshold.json"
    p.write_text(_reseal(d))
    cases[f"(a) {p.stat().st_size / 1e6:.1f} MB, 5,000,000-digit threshold"] = ("verify", str(mpath), str(p))

    d = json.loads(cert.to_json())
    rng = np.random.default_rng(0)

    def big() -> str:  # a distinct ~45,000-digit denominator
        return f"1/{int.from_bytes(rng.bytes(18_700), 'big') | 1}"

    for blk in d["evidence"]["kernel"]:
        for i, row in enumerate(blk):
            blk[i] = [big() for _ in row]
    d["evidence"]["u"] = [big() for _ in d["evidence"]["u"]]
    d["evidence"]["w"] = [big() for _ in d["evidence"]["w"]]
    p = tmp / "big_denominators.json"
    p.write_text(_reseal(d))
    cases[f"(b) {p.stat().st_size / 1e6:.2f} MB, distinct large denominators"] = ("verify", str(mpath), str(p))

    saved = r.save_model(m, tmp / "bomb.json", npz=True)
    doc = json.loads(saved.read_text())
    doc.pop("digest")
    n = int(2.2e9) // 8
    for tag, shape in (("declares its 2.2 GB shape", (n,)), ("declares (5, 2, 5)", (5, 2, 5))):
        import io

        hdr = io.BytesIO()
        np.lib.format.write_array_header_1_0(hdr, {"descr": "<f8", "fortran_order": False, "shape": shape})
        name = f"bomb{len(shape)}.npz"
        with zipfile.ZipFile(tmp / name, "w", zipfile.ZIP_DEFLATED) as z:
            with z.open("transitions.npy", "w", force_zip64=True) as fh:
                fh.write(hdr.getvalue())
                chunk = b"\0" * (1 << 24)
                for _ in range(n * 8 // len(chunk)):
                    fh.write(chunk)
        doc["transitions"] = {"npz": name, "key": "transitions"}
        (tmp / f"bomb{len(shape)}.json").write_text(json.dumps(doc))
        cases[f"(c) {os.path.getsize(tmp / name) / 1e6:.1f} MB npz to 2.2 GB, {tag}"] = \
            ("load", str(tmp / f"bomb{len(shape)}.json"), "-")

    if hasattr(os, "mkfifo"):
        os.mkfifo(tmp / "fifo.npz")
        doc["transitions"] = {"npz": "fifo.npz", "key": "transitions"}
        (tmp / "fifo.json").write_text(json.dumps(doc))
        cases["(d) npz reference that is a FIFO"] = ("load", str(tmp / "fifo.json"), "-")
    return cases


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--python", default=sys.executable, help="interpreter to run the refusals with")
    ap.add_argument("--pythonpath", default=str(ROOT), help="PYTHONPATH for that interpreter (a checkout)")
    ap.add_argument("--timeout", type=float, default=120.0, help="seconds before a case counts as hanging")
    args = ap.parse_args()
    out = {"machine": os.uname().machine, "load": os.getloadavg(), "pythonpath": args.pythonpath, "cases": {}}
    with tempfile.TemporaryDirectory() as t:
        cases = build(Path(t))
        print(f"{'case':<52} {'exit':>4} {'seconds':>8} {'peak RSS MB':>11}  message")
        for name, (kind, a, b) in cases.items():
            t0 = time.perf_counter()
            try:
                p = subprocess.run([args.python, "-c", RUNNER, kind, a, b], capture_output=True, text=True,
                                   timeout=args.timeout, env={**os.environ, "PYTHONPATH": args.pythonpath}, cwd=t)
                line = next((ln for ln in p.stdout.splitlines() if ln.startswith("RESULT")), "RESULT ? ? ? ''")
                _, code, secs, rss, msg = line.split(" ", 4)
                err = p.stderr.strip().splitlines()[-1:] if p.stderr.strip() else []
                msg = msg if msg != "''" else (err[0][:160] if err else "")
            except subprocess.TimeoutExpired:
                code, secs, rss, msg = "hang", f"{time.perf_counter() - t0:.0f}+", "?", "timed out"
            out["cases"][name] = {"exit": code, "seconds": secs, "peak_rss_mb": rss, "message": msg}
            print(f"{name:<52} {code:>4} {secs:>8} {rss:>11}  {msg[:90]}")
    res = HERE / "results" / "hostile.json"
    res.write_text(json.dumps(out, indent=2) + "\n")
    print(f"written {res}")


if __name__ == "__main__":
    main()
