"""hfvctl: hypersonic flight vehicle longitudinal control on python-control.

Implements Dong et al. 2021, "Adaptive accurate tracking control of HFVs in
the presence of dead-zone and hysteresis input nonlinearities": the flexible
HFV plant (:mod:`hfvctl.model.plant`), actuator nonlinearities
(:mod:`hfvctl.blocks.actuators`), reference filters (:mod:`hfvctl.blocks.reference`), the
AATC and CATC controllers (:mod:`hfvctl.blocks.controllers`), the closed loop
(:mod:`hfvctl.loop.closedloop`), trim and linearisation (:mod:`hfvctl.model.trim`),
scenarios and metrics (:mod:`hfvctl.sim.scenarios`, :mod:`hfvctl.sim.metrics`) and
figures (:mod:`hfvctl.studies.figures`). Internal units: ft, slug, lbf, s, rad.
"""

__version__ = "0.1.0"

# lazy: `import hfvctl` imports neither python-control nor CasADi; the names used most
_LAZY = {
    "HFVParams": "hfvctl.model.params", "trim_cruise": "hfvctl.model.trim",
    "linearize_cruise": "hfvctl.model.trim", "hfv_plant": "hfvctl.model.plant",
    "PRESETS": "hfvctl.blocks.controllers", "controller_block": "hfvctl.blocks.controllers",
    "ClosedLoopSpec": "hfvctl.loop.closedloop",
    "Scenario": "hfvctl.sim.scenarios", "run": "hfvctl.sim.scenarios",
    "SolverSettings": "hfvctl.sim.integrate",
    "input_output_response": "hfvctl.sim.response",
    "UntraceableWarning": "hfvctl.sim.tracing", "lookup_table": "hfvctl.sim.tracing",
    "select": "hfvctl.sim.tracing", "check_traceable": "hfvctl.sim.tracing",
    "CampaignSpec": "hfvctl.studies.campaign", "run_campaign": "hfvctl.studies.campaign",
    "RunSettings": "hfvctl.studies.settings", "SearchSpec": "hfvctl.studies.worstcase",
    "TuneSpec": "hfvctl.studies.tune", "GridSpec": "hfvctl.studies.grid",
    "sweep": "hfvctl.studies.grid",
}

__all__ = ["__version__", *_LAZY]


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'hfvctl' has no attribute {name!r}")


def __dir__():
    return sorted(list(globals()) + list(_LAZY))
