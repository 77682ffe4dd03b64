"""What ``hfvctl export`` runs: build, compile and check an export before writing it.

:func:`build_export` is what ``hfvctl export`` runs: the flight software of a closed
loop, discretised, written as C, compiled with warnings as errors and checked against
the step it was generated from, in a temporary directory; only then are the files
moved into the output directory (each by a rename), so a failure leaves nothing
behind.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np

__all__ = ["build_export"]


def build_export(out: str | os.PathLike[str], controller: str = "aatc",
                 preset="tuned", rate: float = 100.0, substeps: int | None = None,
                 name: str = "hfv_law", params=None, controller_kwargs=None,
                 fmu: bool = False, vehicle_fmu: str | None = None) -> list[Path]:
    """Export ``controller`` (``aatc``, ``catc``, ``lqr`` or ``MODULE:FUNCTION``) of
    ``preset`` at ``rate`` [Hz] into ``out``; returns the files written.

    Before anything is written the C is compiled (:data:`hfvctl.export.ccode.CFLAGS`) and
    its step compared with the CasADi step at the initial state and at 64 random points
    near it (relative 1e-12): a ``ValueError`` otherwise, or if no C compiler exists.
    ``fmu``: also ``NAME.fmu`` (:func:`hfvctl.export.fmu.build_fmu`, FMPy needed).
    ``vehicle_fmu``: an actuator case (``ideal``, ``deadzone``, ``hysteresis``); also
    ``NAME_vehicle.fmu``, the vehicle and those actuators as a model-exchange FMU
    (:func:`hfvctl.export.vehicle_fmu.build_vehicle_fmu`, FMPy needed).
    """
    from hfvctl.export.ccode import CLaw, c_compiler, compile_harness, compile_shared, write_c
    from hfvctl.export.discrete import discretise, flight_software, onboard_initial_state
    from hfvctl.export.fmu import build_fmu, fmi_headers
    from hfvctl.export.vehicle_fmu import build_vehicle_fmu
    from hfvctl.loop.closedloop import ClosedLoopSpec

    c_compiler()  # refused before any work
    if fmu or vehicle_fmu is not None:
        fmi_headers()
    spec = ClosedLoopSpec(controller=controller, preset=preset, params=params,
                          controller_kwargs=controller_kwargs,
                          **({} if vehicle_fmu is None else {"actuators": vehicle_fmu}))
    sw = flight_software(spec)
    law = discretise(sw, rate, substeps, onboard_initial_state(spec, sw))
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=out.parent, prefix=f".{out.name}.export-") as tmp:
        files = write_c(law, tmp, name)
        lib = compile_shared(tmp, name)
        compile_harness(tmp, name)
        worst = _self_check(CLaw(lib, law, name), law)
        if not worst <= 1e-12:
            raise ValueError(f"the compiled step differs from the traced one by {worst:.3g} "
                             "(relative): not exported")
        if fmu:
            files.append(build_fmu(law, Path(tmp) / f"{name}.fmu", name))
        if vehicle_fmu is not None:
            files.append(build_vehicle_fmu(spec, Path(tmp) / f"{name}_vehicle.fmu",
                                           f"{name}_vehicle"))
        out.mkdir(exist_ok=True)
        written = []
        for f in files:
            os.replace(f, out / f.name)
            written.append(out / f.name)
    return written


def _self_check(c, law) -> float:
    rng = np.random.default_rng(0)
    x0 = law.initial_state
    u0 = _typical(law.input_labels)
    worst = 0.0
    for k in range(65):
        x = x0 if k == 0 else x0 * (1 + 1e-3 * rng.standard_normal(x0.size))
        u = u0 if k == 0 else u0 * (1 + 1e-3 * rng.standard_normal(u0.size))
        xp, yp = law(x, u)
        xc, yc = c.step_at(x, u)
        for a, b in ((xc, xp), (yc, yp)):
            worst = max(worst, float(np.max(np.abs(a - b) / np.maximum(np.abs(b), 1.0))))
    return worst


def _typical(signals) -> np.ndarray:
    """Values of the inputs near cruise, for the self-check (the trim condition)."""
    from hfvctl.model.trim import trim_cruise

    tr = trim_cruise(7700.0, 85000.0)
    values = dict(zip(("V", "h", "gamma", "theta", "Q"), tr.states[:5]), V_c=7700.0,
                  h_c=85000.0, alpha=tr.alpha)
    return np.array([float(values.get(s, 0.0)) for s in signals])
