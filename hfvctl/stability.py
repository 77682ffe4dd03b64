"""Local stability of a controller design at the cruise trim.

The back-stepping law's proportional part (N̂ = 0, c = 0, so the robust and
|∫e| terms vanish) is a static state feedback. Closing it around the plant
with ideal actuators and the references held at the trim, and linearising
at the trim, gives the local picture: SPEC 5.1 explains why the paper
preset diverges (unstable poles near +35.7 and +3.4 1/s: k_h = 2 rad/ft on
an altitude error in feet) and SPEC 5.3 lists the tuned preset's poles
(≈ −30.9 V, −12.2 Q, −1.43 θ, −0.60 γ, −0.29 h).

Examples
--------
>>> from hfvctl.stability import local_stability
>>> ls = local_stability("tuned")
>>> ls.stable
True
"""

from __future__ import annotations

from dataclasses import dataclass

import control as ct
import numpy as np

from hfvctl.controllers import (
    STAGES,
    ControllerParams,
    controller_law,
    get_preset,
    resolve_controller,
)
from hfvctl.model import STATE_NAMES
from hfvctl.params import HFVParams
from hfvctl.plant import hfv_plant
from hfvctl.trim import _participation, central_jacobian, trim_cruise

__all__ = ["LocalStability", "proportional_part", "local_stability"]


@dataclass(frozen=True)
class LocalStability:
    """Closed-loop eigenvalues of a design's proportional part at trim."""

    preset: str
    eigenvalues: np.ndarray
    dominant: tuple[str, ...]
    """The plant state with the largest participation in each eigenvalue."""
    system: ct.StateSpace
    """The closed-loop linearisation (states: the plant's)."""

    @property
    def stable(self) -> bool:
        """True if every eigenvalue has a negative real part."""
        return bool(np.all(self.eigenvalues.real < 0))

    @property
    def unstable(self) -> np.ndarray:
        """Eigenvalues with a non-negative real part."""
        return self.eigenvalues[self.eigenvalues.real >= 0]

    def as_rows(self) -> list[dict]:
        """One dict per eigenvalue (JSON-ready)."""
        return [{"real": float(l.real), "imag": float(l.imag), "dominant": d}
                for l, d in zip(self.eigenvalues, self.dominant)]


def proportional_part(design: ControllerParams) -> ControllerParams:
    """The design with c = 0, r = 0 and N̂(0) = 0 in every stage."""
    changes = {}
    for s in STAGES:
        changes.update({f"{s}__c": 0.0, f"{s}__r": 0.0, f"{s}__Nhat0": 0.0})
    return design.replace(**changes)


def local_stability(preset: str | ControllerParams = "tuned",
                    params: HFVParams | None = None, V: float = 7700.0,
                    h: float = 85000.0) -> LocalStability:
    """Linearise the plant under the proportional part of a design at the trim.

    Parameters
    ----------
    preset : str or ControllerParams
        A preset name (``paper``, ``tuned``, ``tuned_floor``) or a design.
    params : HFVParams, optional
    V, h : float
        Trim condition [ft/s, ft]; the references are held there.
    """
    design = get_preset(preset) if isinstance(preset, str) else preset
    label = preset if isinstance(preset, str) else design.name
    trim = trim_cruise(V, h, params)
    C = resolve_controller(proportional_part(design), trim.params, trim)
    xc = np.zeros(2 * len(STAGES))
    V_ref, h_ref = trim.states[0], trim.states[1]

    def law(t, x, u, _p):
        out, _ = controller_law(0.0, u[0], u[1], u[2], u[3], u[4], V_ref, h_ref, 0.0, xc, C)
        return np.array([out[0], out[1]])

    feedback = ct.nlsys(None, law, name="proportional_law",
                        inputs=["V", "h", "gamma", "theta", "Q"],
                        outputs=["Phi", "delta_e"])
    plant = hfv_plant(trim.params)
    loop = ct.interconnect([plant, feedback], inplist=[], outlist=list(STATE_NAMES),
                           outputs=list(STATE_NAMES), name="proportional_loop",
                           check_unused=False)
    A = central_jacobian(lambda x: loop.dynamics(0.0, x, []), trim.states)
    lin = ct.ss(A, np.zeros((9, 0)), np.eye(9), np.zeros((9, 0)), states=list(STATE_NAMES),
                outputs=list(STATE_NAMES), name="proportional_loop_lin")
    eigvals, part = _participation(A)
    order = np.argsort(-eigvals.real)
    eigvals, part = eigvals[order], part[:, order]
    dominant = tuple(STATE_NAMES[int(np.argmax(part[:, k]))] for k in range(len(eigvals)))
    return LocalStability(label, eigvals, dominant, lin)
