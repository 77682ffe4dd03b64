"""Example user blocks for the custom-block tests (imported as ``userblocks.blocks:...``)."""

import control as ct
import numpy as np

from hfvctl.blocks.controllers import PRESETS, controller_block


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


def aatc_gains(design_params, trim, h_k=0.2, V_k=1.0, label="mine"):
    """The tuned AATC with its h.k and V.k as keyword arguments: a factory whose kwargs are
    preset fields, so that a run (and a tune) over them can be checked against the
    built-in law with the same fields."""
    design = PRESETS["tuned"].replace(h__k=float(h_k), V__k=float(V_k))
    return controller_block(design, design_params, trim, name=label)


def aatc_tenths(design_params, trim, h_k_tenths=2, V_k=1.0):
    """:func:`aatc_gains` with h.k given in integer tenths: a factory that refuses anything
    but an ``int`` (as one using it for a filter order or a count would fail)."""
    if isinstance(h_k_tenths, bool) or not isinstance(h_k_tenths, int):
        raise TypeError(f"h_k_tenths must be an int, got {h_k_tenths!r}")
    return aatc_gains(design_params, trim, h_k_tenths / 10, V_k)


def aatc_gains_closed(design_params, trim, h_k=0.2, V_k=1.0):
    """:func:`aatc_gains` with its constants closed over instead of kept in the block's
    ``params``: it traces, but each set of values is a graph of its own (the cost the
    tracing contract warns of; ``analysis/bench_tune_factory.py``)."""
    sys = aatc_gains(design_params, trim, h_k, V_k)
    fixed = dict(sys.params)
    return ct.nlsys(lambda t, x, u, p: sys.updfcn(t, x, u, fixed),
                    lambda t, x, u, p: sys.outfcn(t, x, u, fixed),
                    inputs=sys.input_labels, outputs=sys.output_labels,
                    states=sys.state_labels, name="mine_closed")
