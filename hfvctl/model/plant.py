"""The flexible HFV plant as a python-control block.

Examples
--------
>>> from hfvctl.model.plant import hfv_plant
>>> plant = hfv_plant()
>>> plant.state_labels[:3], plant.input_labels
(['V', 'h', 'gamma'], ['Phi', 'delta_e'])
"""

from __future__ import annotations

import control as ct
import numpy as np

from hfvctl.model.equations import (
    INPUT_NAMES,
    STATE_NAMES,
    forces,
    plant_constants,
    plant_derivatives,
)
from hfvctl.model.params import HFVParams

__all__ = ["hfv_plant", "PLANT_OUTPUTS", "DISTURBANCE_NAMES", "plant_outputs"]

#: Additive disturbance inputs: d_V [ft/s²], d_gamma [rad/s], d_Q [rad/s²].
DISTURBANCE_NAMES = ("d_V", "d_gamma", "d_Q")
#: Plant outputs: the states, then derived signals (alpha [rad], qbar
#: [lbf/ft²], T, D, L [lbf/ft], M [lbf·ft/ft], N1, N2 [lbf/ft]).
PLANT_OUTPUTS = STATE_NAMES + ("alpha", "qbar", "T", "D", "L", "M", "N1", "N2")


def plant_outputs(x, u, p):
    """Plant outputs (rows of :data:`PLANT_OUTPUTS`) from states and inputs.

    ``x`` holds the 9 states along its first axis and ``u`` the inputs
    ``(Phi, delta_e)``; a trailing axis (a time grid) is kept.
    """
    alpha = x[3] - x[2]
    return np.stack([*x, alpha, *forces(x[0], x[1], alpha, u[0], u[1], p)])


def hfv_plant(params: HFVParams | None = None, name: str = "hfv",
              disturbance_inputs: bool = False) -> ct.NonlinearIOSystem:
    """Create the flexible HFV longitudinal plant, Eq. (1)-(2).

    Parameters
    ----------
    params : HFVParams, optional
        Model parameters; ``HFVParams()`` (SPEC defaults) if omitted.
    name : str
        System name.
    disturbance_inputs : bool
        If True, add inputs ``d_V`` [ft/s²], ``d_gamma`` [rad/s] and
        ``d_Q`` [rad/s²], additive on V̇, γ̇ and Q̇.

    Returns
    -------
    control.NonlinearIOSystem
        States ``V, h, gamma, theta, Q, eta1, eta1_dot, eta2, eta2_dot``;
        inputs ``Phi, delta_e`` (and the disturbances); outputs
        :data:`PLANT_OUTPUTS`.

    Examples
    --------
    >>> import numpy as np
    >>> from hfvctl.model.plant import hfv_plant
    >>> plant = hfv_plant()
    >>> dx = plant.dynamics(0.0, [7700, 85000, 0, 0.03, 0, 0, 0, 0, 0], [0.27, 0.2])
    >>> bool(np.isfinite(dx).all())
    True
    """
    params = HFVParams() if params is None else params
    if not isinstance(params, HFVParams):
        raise ValueError(f"params must be an HFVParams, got {type(params).__name__}")
    inputs = INPUT_NAMES + (DISTURBANCE_NAMES if disturbance_inputs else ())

    # the model's constants are python-control parameters (``params["hfv"]``), so a compiled
    # loop takes another vehicle as new parameter values (hfvctl.sim.tracing)
    def updfcn(t, x, u, params):
        d = (u[2], u[3], u[4]) if disturbance_inputs else (0.0, 0.0, 0.0)
        return np.array(plant_derivatives(*x, u[0], u[1], *d, params["hfv"]))

    def outfcn(t, x, u, params):
        return plant_outputs(x, u, params["hfv"])

    return ct.nlsys(updfcn, outfcn, name=name, states=list(STATE_NAMES),
                    inputs=list(inputs), outputs=list(PLANT_OUTPUTS),
                    params={"hfv": plant_constants(params)})
