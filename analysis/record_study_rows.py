"""Record the store rows of a small campaign, worst-case search and tune: the restructuring guard.

Issue 25 moves the study code into one engine and subpackages; behaviour must
not change. This script runs three small studies (2 s horizons, SPEC 9
disturbances in the campaign) on today's code and writes every row they
store, wall times excluded, to ``tests/data/study_rows.json``;
``tests/test_study_rows.py`` runs the same studies and asserts the same rows,
value for value. Re-record only for a change that is meant to alter rows
(an engine change that moves results in the last digits, say), and say why
in the commit message.

    python analysis/record_study_rows.py
"""

from __future__ import annotations

import json
import math
import os
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "tests" / "data" / "study_rows.json"

#: Columns that measure the machine, not the model.
VOLATILE = ("wall_time_s",)


def specs() -> dict:
    """The three studies: small, but each exercises its own proposer."""
    from hfvctl.sim.disturbances import load_disturbances
    from hfvctl.studies.campaign import CampaignSpec
    from hfvctl.studies.tune import TuneSpec, parse_tunables
    from hfvctl.studies.worstcase import SearchSpec

    d9 = load_disturbances(ROOT / "analysis" / "disturbances_spec9.toml")
    return {
        "campaign": CampaignSpec(n=4, seed=5, cases=("deadzone", "hysteresis"),
                                 controllers=("aatc", "catc"), preset="robust",
                                 dispersion="20%", disturbances=d9, t_final=2.0),
        "worstcase": SearchSpec(requirements=("abs(e_h_final) <= 0.05",), budget=8,
                                screening=4, t_final=2.0, preset="robust", dispersion="20%",
                                seed=3),
        "tune": TuneSpec(tunables=parse_tunables({"h": {"k": [0.2, 1.0, "log"]},
                                                  "gamma": {"ki": [0.0, 20.0]}}),
                         preset="robust", models=2, dispersion="20%", seed=3, t_final=2.0,
                         budget=6, popsize=3,
                         requirements=("envelope", "abs(e_h_final) <= 0.5"),
                         objective="max(abs(e_V_final))"),
    }


def _plain(v):
    if isinstance(v, float) and not math.isfinite(v):
        return repr(v)  # JSON has no NaN: 'nan', 'inf'
    return v


def study_rows(kind: str, spec, out: Path) -> list[dict]:
    """Run one study into ``out`` and return its rows, volatile columns dropped."""
    from hfvctl.studies.campaign import run_campaign
    from hfvctl.studies.store import Store
    from hfvctl.studies.tune import tune
    from hfvctl.studies.worstcase import search

    run = {"campaign": run_campaign, "worstcase": search, "tune": tune}[kind]
    run(spec, out)
    with Store(out / "store.sqlite") as st:
        return [{k: _plain(v) for k, v in r.items() if k not in VOLATILE}
                for r in st.rows(kind)]


def environment() -> dict:
    """The libraries whose arithmetic the rows depend on, to the last bit."""
    import platform

    import casadi
    import control
    import numpy
    import scipy

    return {"python": ".".join(platform.python_version_tuple()[:2]),
            "numpy": numpy.__version__, "scipy": scipy.__version__,
            "casadi": casadi.__version__, "control": control.__version__}


def main() -> None:
    data = {"environment": environment()}
    with tempfile.TemporaryDirectory() as tmp:
        for kind, spec in specs().items():
            data[kind] = study_rows(kind, spec, Path(tmp) / kind)
            print(f"{kind}: {len(data[kind])} rows", file=sys.stderr)
    OUT.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.NamedTemporaryFile("w", dir=OUT.parent, delete=False, suffix=".tmp") as f:
        json.dump(data, f, indent=0, sort_keys=True)
    os.chmod(f.name, 0o644)
    os.replace(f.name, OUT)


if __name__ == "__main__":
    main()
