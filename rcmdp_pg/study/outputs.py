"""Files written by a study: tables, policies, models, certificates, samples and the JSON document."""

from __future__ import annotations

import io
import json
import math
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from rcmdp_lp import RCMDP

from .reports import StudyResult

__all__: list[str] = []


def _atomic_text(path: Path, text: str) -> None:
    from rcmdp_lp._io import atomic_write_text

    atomic_write_text(path, text)


def _write_outputs(result: StudyResult, out: Path, est: RCMDP, true: RCMDP, certs: dict, sims: dict,
                   post_vals: dict, trained: dict) -> dict[str, str]:
    from rcmdp_lp import save_model, save_policy
    from rcmdp_lp._io import atomic_write_bytes

    name = result.config.domain
    files: dict[str, str] = {}
    pol_dir = out / f"{name}_policies"
    pol_dir.mkdir(exist_ok=True)
    for rep in result.variants:
        p = pol_dir / f"{rep.row}.json"
        save_policy(rep.policy, p)
        files[f"policy:{rep.row}"] = str(p)
        trained[rep.row].save(pol_dir / f"{rep.row}.pgresult.npz")
        files[f"pgresult:{rep.row}"] = str(pol_dir / f"{rep.row}.pgresult.npz")
        if rep.row in certs:
            c = pol_dir / f"{rep.row}.certificate.json"
            _atomic_text(c, certs[rep.row].to_json())
            files[f"certificate:{rep.row}"] = str(c)
    me, mt = out / f"{name}_model_estimated.json", out / f"{name}_model_true.json"
    save_model(est, me, description=f"{name}: estimated from n={result.config.n} samples per (s,a), "
               f"seed {result.config.seed}, Hoeffding L1 ball delta={result.config.delta}, "
               "budget d0 chosen by the study")
    save_model(true, mt, description=f"{name}: the true model, budget d0 of the study")
    files["model_estimated"], files["model_true"] = str(me), str(mt)
    buf = io.BytesIO()
    np.savez(buf, **{f"returns_{k}": v for k, v in sims.items()},
             **{f"posterior_constraint_{k}": v for k, v in post_vals.items()})
    atomic_write_bytes(out / f"{name}_samples.npz", buf.getvalue())
    files["samples"] = str(out / f"{name}_samples.npz")
    files["table_csv"] = str(out / f"{name}_table.csv")
    files["table_md"] = str(out / f"{name}_table.md")
    files["figure_returns"] = str(out / f"{name}_returns.png")
    files["figure_constraints"] = str(out / f"{name}_constraints.png")
    files["json"] = str(out / f"{name}_study.json")
    result = replace(result, files=files)
    _atomic_text(Path(files["table_csv"]), result.table_csv())
    _atomic_text(Path(files["table_md"]), result.table_markdown() + "\n" + result.claims_markdown())
    return files


def _jsonable(x: Any) -> Any:
    """Strict-JSON copy: NaN / inf floats become None (e.g. the shift columns of non-inventory domains)."""
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (float, np.floating)):
        return float(x) if math.isfinite(x) else None
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x


def _write_json(result: StudyResult) -> None:
    _atomic_text(Path(result.files["json"]), json.dumps(_jsonable(result.to_dict()), indent=1, allow_nan=False) + "\n")

