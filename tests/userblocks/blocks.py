"""Example user blocks for the custom-block tests (imported as ``userblocks.blocks:...``)."""

import control as ct
import numpy as np

from hfvctl.controllers import PRESETS, controller_block


def aatc_again(design_params, trim):
    """The built-in tuned AATC, rebuilt from its public factory."""
    return controller_block(PRESETS["tuned"], design_params, trim, name="mine")


def lagged_actuator(signal):
    """A first-order actuator (τ = 0.02 s) of one's own."""
    return ct.nlsys(lambda t, x, u, p: (u - x) / 0.02, lambda t, x, u, p: x,
                    inputs=[f"{signal}_cmd"], outputs=[signal], states=["x"], name="lag")


def no_commands(design_params, trim):
    """Lacks delta_e_cmd."""
    return ct.nlsys(None, lambda t, x, u, p: np.array([0.27]), inputs=["V"],
                    outputs=["Phi_cmd"], name="bad")


def reads_wind(design_params, trim):
    """Reads a signal the loop does not have."""
    return ct.nlsys(None, lambda t, x, u, p: np.array([0.27, 0.2]), inputs=["wind"],
                    outputs=["Phi_cmd", "delta_e_cmd"], name="bad")


def raises(design_params, trim):
    raise RuntimeError("no design for you")


def not_a_system(design_params, trim):
    return 42


def takes_no_arguments():
    return None
