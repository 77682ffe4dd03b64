"""Issue 17's tuning results (a), (b), (c), each a `hfvctl.studies.tune` run with its validation.

    python analysis/tune_results.py --part a --workers 2
    python analysis/tune_results.py --part a_margin --models 32 --budget 100 --workers 2
    python analysis/tune_results.py --part b --workers 2
    python analysis/tune_results.py --part c --workers 2

(a) from `tuned`, the stage gains (k, k_i, iota floors) on 16 samples + the nominal at
    L = 20 %, hard requirements = the `robust` targets (|e_V(200)| <= 1e-4 ft/s,
    |e_h(200)| <= 1e-3 ft, no chattering, envelope), objective: the largest smallest
    robustness; held out: 200 samples of another seed at L = 20 % and at L = 30 %, beside
    `robust` on the same samples.
(b) from `robust`, under the SPEC 9 disturbances at L = 10 %: minimise p95 of max |e_h|
    after 20 s over 16 samples + nominal (envelope and no elevator jumps, command and
    surface, hard); held out 200.
(a_margin) as (a), with every linear loop's disk margin >= 0.6 a hard requirement too
    (run with --models 32).
(c) the faithful AATC (decaying iota, no k_i, no iota floors) from `tuned`, L = 10 %:
    burst-free (no chattering, envelope) hard, objective p95 |e_V(200)|; held out 200.

Each part writes analysis/results/tune_<part>.json and its tuned preset
analysis/results/tune_<part>_preset.toml; the stores stay in --out (resumable).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

from hfvctl._io import atomic_write_text
from hfvctl.blocks.controllers import get_preset, load_preset, preset_to_toml
from hfvctl.sim.disturbances import load_disturbances
from hfvctl.studies.dispersions import spec_at_level
from hfvctl.studies.engine import Session
from hfvctl.studies.executor import Executor
from hfvctl.studies.tune import (
    TuneSpec,
    before_after_table,
    parse_tunables,
    summary,
    tune,
    validate,
)

HERE = Path(__file__).parent
TARGETS = ("envelope", "no chattering", "abs(e_V_final) <= 1e-4", "abs(e_h_final) <= 1e-3")

STAGE_GAINS = {
    "V": {"k": [0.3, 5.0, "log"], "ki": [0.0, 40.0]},
    "h": {"k": [0.05, 2.0, "log"], "ki": [0.0, 1.0], "iota_floor": [0.0, 0.3]},
    "gamma": {"k": [1.0, 50.0, "log"], "ki": [0.0, 30.0], "iota_floor": [0.0, 0.3]},
    "theta": {"k": [0.5, 10.0, "log"], "iota_floor": [0.0, 0.3]},
    "Q": {"k": [5.0, 60.0, "log"], "iota_floor": [0.0, 0.3]},
}
PROPORTIONAL = {s: {"k": g["k"]} for s, g in STAGE_GAINS.items()}
PARTS = {
    "a": dict(tunables=STAGE_GAINS, preset="tuned", requirements=TARGETS,
              objective="maximize min(rho)", dispersion="20%", extra_levels=(0.3,),
              compare=("robust",)),
    # (a) again with a linear-margin requirement: the first (a) met every training model but
    # lost 7/200 held-out samples to bursts and slow altitude convergence, with disk margins
    # 0.57/0.20/0.31 (δe/Φ/h) where `robust` has 1.04/0.66/0.70
    "a_margin": dict(tunables=STAGE_GAINS, preset="tuned", requirements=TARGETS,
                     objective="maximize min(rho)", dispersion="20%", extra_levels=(0.3,),
                     compare=("robust",), min_disk_margin=0.6),
    # "no chattering" flags every model under the SPEC 9 noise (Φ's total variation
    # 0.020-0.025 /s > 0.02 /s), whatever the gains: the "no elevator jumps" instead
    "b": dict(tunables=STAGE_GAINS, preset="robust",
              requirements=("envelope", "delta_e_cmd.jumps <= 0.5", "delta_e.jumps <= 0.5"),
              objective="p95(max_abs_e_h_after_20s)", dispersion="10%",
              disturbances=HERE / "disturbances_spec9.toml", compare=()),
    "c": dict(tunables={**PROPORTIONAL, "iota_num": [0.1, 10.0, "log"],
                        "iota_offset": [0.01, 10.0, "log"]},
              preset="tuned", requirements=("envelope", "no chattering"),
              objective="p95(abs(e_V_final))", dispersion="10%", compare=()),
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--part", choices=sorted(PARTS), required=True)
    ap.add_argument("--budget", type=int, default=120, help="candidates")
    ap.add_argument("--models", type=int, default=16)
    ap.add_argument("--validation", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default="/tmp/hfvctl_tune")
    ap.add_argument("--preset", default=None,
                    help="start from this preset (a name or file) instead of the part's")
    ap.add_argument("--objective", default=None, help="instead of the part's")
    ap.add_argument("--sigma0", type=float, default=0.2)
    ap.add_argument("--compare", action="append", default=None, help="instead of the part's")
    ap.add_argument("--name", default=None, help="results name (default: the part)")
    args = ap.parse_args()
    part = dict(PARTS[args.part])
    for key in ("preset", "objective", "compare"):
        if getattr(args, key) is not None:
            part[key] = getattr(args, key)
    if part["compare"] == ["none"]:
        part["compare"] = ()
    if str(part["preset"]).endswith(".toml"):
        part["preset"] = load_preset(part["preset"])
    name = args.name or args.part
    out = Path(args.out) / name
    dist = part.get("disturbances")
    spec = TuneSpec(tunables=parse_tunables(part["tunables"]), preset=part["preset"],
                    requirements=part["requirements"], objective=part["objective"],
                    models=args.models, dispersion=part["dispersion"], seed=args.seed,
                    disturbances=load_disturbances(dist) if dist else None,
                    budget=args.budget, min_disk_margin=part.get("min_disk_margin", 0.0),
                    sigma0=args.sigma0)
    t0 = time.perf_counter()

    best = [float("inf")]

    def progress(done, budget, s):
        best[0] = min(best[0], s.cost)
        print(f"[{time.perf_counter() - t0:7.0f} s] {done}/{budget}: violation {s.violation:.4g} "
              f"(meet {s.n_meeting}/{s.n}, obj {s.objective:.4g}); best {best[0]:.6g}",
              flush=True)

    with Executor(args.workers) as ex:
        res = tune(spec, out, executor=ex, validation=args.validation,
                   validation_seed=args.seed + 1, compare=part["compare"], progress=progress)
        extra = {}
        with Session(out, executor=ex) as session:
            for L in part.get("extra_levels", ()):
                s_L = dataclasses.replace(spec, dispersion=spec_at_level(L))
                extra[f"{100 * L:g}%"] = {
                    label: dataclasses.asdict(validate(s_L, d, args.validation, args.seed + 1,
                                                       session, f"validate-L{100 * L:g}-{label}"))
                    for label, d in [("result", res.best)] +
                    [(c, get_preset(c)) for c in part["compare"]]}
    s = summary(res)
    s["held_out_other_levels"] = extra
    s["wall_time_s"] = time.perf_counter() - t0
    s["command"] = "python analysis/tune_results.py " + " ".join(sys.argv[1:])
    s["table"] = before_after_table(res)
    print(s["table"])
    for level, by in extra.items():
        print(f"held out at {level}: " + ", ".join(
            f"{k} {v['n_meeting']}/{v['n']}" for k, v in by.items()))
    res_dir = HERE / "results"
    atomic_write_text(res_dir / f"tune_{name}.json", json.dumps(s, indent=2) + "\n")
    atomic_write_text(res_dir / f"tune_{name}_preset.toml", preset_to_toml(res.best))
    print(f"wrote {res_dir / f'tune_{name}.json'}")


if __name__ == "__main__":
    main()
