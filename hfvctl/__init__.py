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
