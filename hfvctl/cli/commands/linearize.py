"""``hfvctl linearize``: linearise at trim: modes and zeros."""

from __future__ import annotations

import sys

from hfvctl.cli.commands import COMMANDS
from hfvctl.cli.options import (
    _cplx,
    _dumps,
    _params,
    flight_condition,
)


def _linearization_summary(args) -> dict:
    from hfvctl.model.trim import linearize_cruise, modal_summary, trim_cruise

    tr = trim_cruise(args.V, args.h, _params(args))
    lin = linearize_cruise(trim=tr)
    ms = modal_summary(lin)
    return {
        "V": tr.V, "h": tr.h,
        "modes": [{"label": m.label, "real": m.eigenvalue.real, "imag": m.eigenvalue.imag,
                   "damping": m.damping, "frequency": m.frequency,
                   "dominant_state": m.dominant_state} for m in ms.modes],
        "zeros_delta_e_to_h": [[z.real, z.imag] for z in ms.zeros_de_h],
        "zeros_Phi_delta_e_to_V_h": [[z.real, z.imag] for z in ms.zeros_mimo],
        "A": lin.A, "B": lin.B, "states": list(lin.state_labels),
        "inputs": list(lin.input_labels),
    }


def cmd_linearize(args) -> int:
    d = _linearization_summary(args)
    if args.json:
        sys.stdout.write(_dumps(d))
        return 0
    print(f"Open-loop modes at V = {d['V']:g} ft/s, h = {d['h']:g} ft (1/s)")
    print(f"  {'mode':<14}{'eigenvalue':>24}{'damping':>10}{'|λ| rad/s':>11}")
    for m in d["modes"]:
        print(f"  {m['label']:<14}{_cplx(m['real'], m['imag']):>24}{m['damping']:>10.4f}"
              f"{m['frequency']:>11.4f}")
    print("Transmission zeros delta_e -> h: "
          + ", ".join(_cplx(*z) for z in d["zeros_delta_e_to_h"]))
    print("Transmission zeros (Phi, delta_e) -> (V, h): "
          + (", ".join(_cplx(*z) for z in d["zeros_Phi_delta_e_to_V_h"]) or "none"))
    return 0


def add_parser(sub) -> None:
    sp = sub.add_parser("linearize", help=COMMANDS["linearize"])
    flight_condition(sp)
    sp.set_defaults(func=cmd_linearize)
