"""hfvctl: hypersonic flight vehicle longitudinal control on python-control.

Implements Dong et al. 2021, "Adaptive accurate tracking control of HFVs in
the presence of dead-zone and hysteresis input nonlinearities": the flexible
HFV plant (:mod:`hfvctl.plant`), actuator nonlinearities
(:mod:`hfvctl.actuators`), reference filters (:mod:`hfvctl.reference`), the
AATC and CATC controllers (:mod:`hfvctl.controllers`), the closed loop
(:mod:`hfvctl.closedloop`), trim and linearisation (:mod:`hfvctl.trim`),
scenarios and metrics (:mod:`hfvctl.scenarios`, :mod:`hfvctl.metrics`) and
figures (:mod:`hfvctl.figures`). Internal units: ft, slug, lbf, s, rad.
"""

__version__ = "0.1.0"

__all__ = ["__version__", "input_output_response", "UntraceableWarning", "lookup_table",
           "select", "check_traceable"]

# lazy: `import hfvctl` imports neither python-control nor CasADi
_LAZY = {"input_output_response": "hfvctl.response", "UntraceableWarning": "hfvctl.tracing",
         "lookup_table": "hfvctl.tracing", "select": "hfvctl.tracing",
         "check_traceable": "hfvctl.tracing"}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'hfvctl' has no attribute {name!r}")


def __dir__():
    return sorted(list(globals()) + list(_LAZY))
