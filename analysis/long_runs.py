"""Long runs (600 s): does the altitude channel stay smooth? (SPEC 5.3)

Runs the ideal-actuator AATC climb to 600 s with the ``tuned`` and
``tuned_floor`` presets and prints, per 50 s window, max |e_h|, max |e_V| and
the sign changes per second of d(δe_cmd)/dt. About 3 minutes per preset.

    python analysis/long_runs.py
"""

from __future__ import annotations

import numpy as np

from hfvctl.sim.metrics import chattering
from hfvctl.sim.scenarios import Scenario, run


def main() -> None:
    for preset in ("tuned", "tuned_floor"):
        r = run(Scenario(case="ideal", preset=preset, t_final=600.0))
        print(f"{preset}: {r.status}, wall {r.wall_time:.0f} s")
        for a, b in ((150, 200), (350, 400), (550, 600)):
            sel = (r.t >= a) & (r.t <= b)
            flips, rate_rms = chattering(r.t, r["delta_e_cmd"], (a, b))
            print(f"  [{a}, {b}] s: max|e_h| = {np.abs(r['e_h'][sel]).max():.3g} ft, "
                  f"max|e_V| = {np.abs(r['e_V'][sel]).max():.2g} ft/s, "
                  f"d(δe_cmd)/dt sign changes {flips:.2f}/s, rate RMS {rate_rms:.2g} rad/s")


if __name__ == "__main__":
    main()
