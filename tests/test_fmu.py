"""The exported law as an FMI 2.0 co-simulation FMU (issue 27, item 5), checked by code
nobody here wrote: FMPy's validation of the model description and binary, and FMPy's
``simulate_fmu`` (step size and output interval 1/rate, the inputs step-held) against the
C harness's outputs on the same input vectors, by sample index (FMPy records the outputs
after each ``doStep``: its row k + 1 is the law's sample k).
"""

import subprocess

import numpy as np
import pytest
from fmpy import read_model_description, simulate_fmu
from fmpy.validation import validate_fmu

from hfvctl.export.ccode import compile_harness, write_c
from hfvctl.export.discrete import discretise, flight_software, onboard_initial_state
from hfvctl.export.fmu import build_fmu
from hfvctl.loop.closedloop import ClosedLoopSpec

RATE = 100.0


@pytest.fixture(scope="module", params=[("aatc", "robust"), ("lqr", "tuned")],
                ids=["robust AATC", "LQR"])
def built(request, tmp_path_factory):
    controller, preset = request.param
    spec = ClosedLoopSpec(controller=controller, preset=preset, actuators="hysteresis")
    sw = flight_software(spec)
    law = discretise(sw, RATE, initial_state=onboard_initial_state(spec, sw))
    d = tmp_path_factory.mktemp("fmu")
    return spec, law, build_fmu(law, d / "hfv_law.fmu"), d


def test_fmpy_validates_the_fmu(built):
    _, law, fmu, _ = built
    assert validate_fmu(str(fmu)) == []
    md = read_model_description(str(fmu))
    names = [v.name for v in md.modelVariables]
    assert names[:len(law.input_labels)] == list(law.input_labels)
    assert [v.name for v in md.modelVariables if v.causality == "output"] == \
        list(law.output_labels)
    assert md.coSimulation.modelIdentifier == "hfv_law"
    assert md.defaultExperiment.stepSize == repr(1.0 / RATE)


def test_fmpy_reproduces_the_harness_by_sample_index(built):
    spec, law, fmu, d = built
    write_c(law, d / "c")
    exe = compile_harness(d / "c")
    tr = spec.trim
    base = {"V_c": 8000.0, "h_c": 86000.0, **dict(zip(("V", "h", "gamma", "theta", "Q"),
                                                       tr.states[:5]))}
    n = 120
    rng = np.random.default_rng(3)
    U = np.array([[base[s] * (1 + 1e-3 * rng.standard_normal()) for s in law.input_labels]
                  for _ in range(n)])
    text = "\n".join(",".join(f"{v:.17g}" for v in u) for u in U) + "\n"
    res = subprocess.run([str(exe)], input=text, capture_output=True, text=True, check=True)
    harness = np.array([[float(v) for v in line.split(",")[:len(law.output_labels)]]
                        for line in res.stdout.splitlines()])
    inputs = np.array([(k / RATE, *u) for k, u in enumerate(U)],
                      dtype=[("time", float)] + [(s, float) for s in law.input_labels])
    sim = simulate_fmu(str(fmu), step_size=1 / RATE, output_interval=1 / RATE,
                       stop_time=(n - 1) / RATE, input=inputs,
                       output=list(law.output_labels))
    got = np.column_stack([sim[s] for s in law.output_labels])[1:]
    ref = harness[:got.shape[0]]
    assert got.shape[0] == n - 1
    bound = 1e-12 * np.maximum(np.abs(ref), np.ptp(ref, axis=0))
    assert np.all(np.abs(got - ref) <= bound)
