"""The vehicle and actuators as an FMI 2.0 model-exchange FMU (issue 27, item 5), checked
by code nobody here wrote: FMPy's validation; FMPy's FMI calls against python-control's
own ``dynamics`` and ``output`` of the vehicle system; FMPy's CVode simulation against
python-control's ``input_output_response`` (scipy's DOP853).

FMPy 0.3's model-exchange driver sets continuous inputs at its communication points
only (not in CVode's right-hand side), and CVode integrates past each point and
interpolates back, so with inputs that vary in time its result is not the held-input
solution either (measured: 1e-4 of each output's range, whatever the tolerance). That is
the importer, not the FMU: the simulation check uses constant inputs off the trim, and
the right-hand side is checked point by point, hysteresis branches included.
"""

import control as ct
import numpy as np
import pytest
from clirun import run_cli
from fmpy import extract, read_model_description, simulate_fmu
from fmpy.fmi2 import FMU2Model, fmi2Real
from fmpy.validation import validate_fmu

from hfvctl.export.vehicle_fmu import build_vehicle_fmu, vehicle_trace
from hfvctl.loop.closedloop import ClosedLoopSpec


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    spec = ClosedLoopSpec(controller="lqr", actuators="hysteresis")
    fmu = build_vehicle_fmu(spec, tmp_path_factory.mktemp("vehicle") / "hfv_vehicle.fmu")
    return spec, vehicle_trace(spec), fmu


def test_fmpy_validates_the_model_exchange_fmu(built):
    spec, (vehicle, traced, x0, p, names), fmu = built
    assert validate_fmu(str(fmu)) == []
    md = read_model_description(str(fmu))
    assert md.coSimulation is None and md.modelExchange.modelIdentifier == "hfv_vehicle"
    by = {c: [v.name for v in md.modelVariables if v.causality == c]
          for c in ("input", "output", "parameter")}
    assert by["input"] == list(vehicle.input_labels)
    assert by["output"] == list(vehicle.output_labels)
    assert "hfv.m" in by["parameter"] and len(by["parameter"]) == len(p)
    states = [d.variable.derivative.name for d in md.derivatives]
    assert states == list(vehicle.state_labels)
    start = {v.name: float(v.start) for v in md.modelVariables if v.start is not None}
    assert [start[s] for s in states] == list(x0)
    assert [start[s] for s in ("Phi_cmd", "delta_e_cmd")] == list(spec.initial_commands())


def test_derivatives_and_outputs_through_fmi_are_python_controls(built):
    spec, (vehicle, traced, x0, p, names), fmu = built
    md = read_model_description(str(fmu))
    d = extract(str(fmu))
    m = FMU2Model(guid=md.guid, unzipDirectory=d, modelIdentifier="hfv_vehicle",
                  instanceName="check")
    m.instantiate()
    m.setupExperiment(startTime=0.0)
    m.enterInitializationMode()
    m.exitInitializationMode()
    m.enterContinuousTimeMode()
    ref = {v.name: v.valueReference for v in md.modelVariables}
    u0 = np.array([*spec.initial_commands(), 0.0, 0.0, 0.0])
    n = x0.size
    rng = np.random.default_rng(5)
    worst, servo_rates = 0.0, []
    for _ in range(12):
        # states off the trim, commands either side of the servos' positions: both
        # branches of the hysteresis and of the servo's motion
        x = x0 * (1 + 1e-2 * rng.standard_normal(n)) + 1e-3 * rng.standard_normal(n)
        u = u0 + 1e-2 * rng.standard_normal(u0.size)
        t = rng.uniform(0.0, 200.0)
        m.setTime(t)
        m.setContinuousStates((fmi2Real * n)(*x), n)
        m.setReal([ref[s] for s in vehicle.input_labels], list(u))
        dx = (fmi2Real * n)()
        m.fmi2GetDerivatives(m.component, dx, n)
        y = np.array(m.getReal([ref[s] for s in vehicle.output_labels]))
        for got, want in ((np.array(dx[:]), vehicle.dynamics(t, x, u)),
                          (y, vehicle.output(t, x, u))):
            worst = max(worst, float(np.max(np.abs(got - want) / np.maximum(np.abs(want),
                                                                              1e-300))))
        servo_rates.append(dx[list(vehicle.state_labels).index("delta_e_actuator_delta_e_servo")])
    m.terminate()
    m.freeInstance()
    assert min(servo_rates) < 0 < max(servo_rates)   # both directions were checked
    # the same operations compiled: equal to rounding (measured 0)
    assert worst <= 1e-12


def test_fmpy_cvode_simulation_is_python_controls_response(built):
    spec, (vehicle, traced, x0, p, names), fmu = built
    u = np.array([*spec.initial_commands(), 0.0, 0.0, 0.0])
    u[0] += 0.01      # throttle and elevator off the trim: every state moves
    u[1] += 0.002
    T = np.linspace(0.0, 2.0, 201)
    rows = np.array([(0.0, *u), (2.0, *u)],
                    dtype=[("time", float)] + [(s, float) for s in vehicle.input_labels])
    sim = simulate_fmu(str(fmu), stop_time=2.0, output_interval=0.01, input=rows,
                       relative_tolerance=1e-10, output=list(vehicle.output_labels))
    r = ct.input_output_response(vehicle, T, np.tile(u[:, None], (1, T.size)), x0,
                                 solve_ivp_method="DOP853",
                                 solve_ivp_kwargs=dict(rtol=1e-12, atol=1e-10))
    assert np.allclose(sim["time"], T, rtol=0, atol=1e-12)
    for i, s in enumerate(vehicle.output_labels):
        want = r.outputs[i]
        # two integrators at rtol 1e-10 / 1e-12 agree to ~1e-8 of each output's range
        # (measured); 1e-6 is far below what a wrong coefficient would move
        assert np.max(np.abs(sim[s] - want)) <= 1e-6 * np.ptp(want), s


def test_a_name_that_is_not_c_is_refused(tmp_path):
    with pytest.raises(ValueError, match="C identifier"):
        build_vehicle_fmu(ClosedLoopSpec(), tmp_path / "x.fmu", name="not c")
    assert not (tmp_path / "x.fmu").exists()


def test_export_writes_the_vehicle_fmu_beside_the_law(tmp_path):
    out = tmp_path / "law"
    res = run_cli(["export", "--controller", "lqr", "--rate", "50", "--vehicle-fmu",
                   "deadzone", "--out", str(out)])
    assert res.returncode == 0, res.stderr
    fmu = out / "hfv_law_vehicle.fmu"
    assert validate_fmu(str(fmu)) == []
    md = read_model_description(str(fmu))
    assert md.modelExchange.modelIdentifier == "hfv_law_vehicle"
    # the dead-zone case has no hysteresis states
    assert not any("ell" in d.variable.derivative.name for d in md.derivatives)
