"""Any closed loop linearised at trim (hfvctl.loop.stability.closed_loop_linearisation) and its
loop margins, against two independent references: the AATC law's linear part linearised
by hand (:func:`hfvctl.loop.stability.linear_loop`, a second implementation of the law) and
the LQR design's own margins (its design-model matrices and gain)."""

import json
import warnings

import numpy as np
import pytest

from hfvctl.blocks.controllers import get_preset
from hfvctl.cli.main import main
from hfvctl.loop.closedloop import ClosedLoopSpec, _lqr_design
from hfvctl.loop.stability import (
    NotAtRest,
    closed_loop_margins,
    closed_loop_report,
    integral_part,
    integral_stability,
    loop_margins,
)

FACTORY = "userblocks.blocks:aatc_gains"
#: A gain margin above this (120 dB) is no limit: the loop gain at its phase crossover is
#: below 1e-6, where two linearisations' rounding decides its digits.
NO_GAIN_LIMIT = 1e6


@pytest.mark.parametrize("preset", ["tuned", "robust"])
def test_the_python_control_loop_gives_the_margins_of_the_law_linearised_by_hand(preset):
    # the linear part (N̂ = 0, c = r = 0) is what linear_loop linearises by hand
    spec = ClosedLoopSpec(design=integral_part(get_preset(preset)))
    got = closed_loop_margins(spec, servo_tau=0.03)
    for loop in ("delta_e", "Phi"):
        want = loop_margins(preset, loop, servo_tau=0.03)
        # two central-difference linearisations, O(step²) = 1e-10 apart; margins to 1e-8
        for field in ("disk_margin", "phase_margin", "gain_crossover", "gain_margin"):
            g, w = getattr(got[loop], field), getattr(want, field)
            if field == "gain_margin" and w > NO_GAIN_LIMIT:
                # |L| at the phase crossover is at the linearisations' rounding level (the
                # Φ loop of `tuned`: ~1e-15), so the number is noise and may be inf; both
                # routes must only agree that no gain limits the loop
                assert g > NO_GAIN_LIMIT, (loop, field, g, w)
                continue
            assert g == pytest.approx(w, rel=1e-8), (loop, field)


def test_lqr_margins_are_the_design_margins():
    spec = ClosedLoopSpec(controller="lqr")
    design = _lqr_design(spec.controller_model, spec.V0, spec.h0, spec.design_trim)
    got = closed_loop_margins(spec, servo_tau=0.0)  # the design's margins have no servo
    for loop in ("delta_e", "Phi"):
        want = design.margins[loop]
        # the design's A, B come from a linearisation of their own (1e-6 apart observed)
        assert got[loop].phase_margin == pytest.approx(want.phase_margin, rel=1e-5)
        assert got[loop].gain_crossover == pytest.approx(want.gain_crossover, rel=1e-5)
    assert got["delta_e"].gain_margin == pytest.approx(design.margins["delta_e"]
                                                       .gain_margin_lower, rel=1e-5)


def test_a_factory_of_your_own_linearises_as_the_built_in_law_it_reproduces():
    mine = closed_loop_margins(ClosedLoopSpec(controller=FACTORY,
                                              controller_kwargs={"h_k": 0.6}))
    builtin = closed_loop_margins(ClosedLoopSpec(design=get_preset("tuned")
                                                 .replace(h__k=0.6)))
    default = closed_loop_margins(ClosedLoopSpec(controller=FACTORY))
    for loop in ("delta_e", "Phi"):
        assert mine[loop].disk_margin == pytest.approx(builtin[loop].disk_margin, rel=1e-9)
        assert mine[loop].phase_margin == pytest.approx(builtin[loop].phase_margin, rel=1e-9)
    # and the argument moved the loop (h.k 0.6 against the default 0.2: the lower gain
    # margin at delta_e, 0.117 against 0.142)
    assert abs(mine["delta_e"].gain_margin / default["delta_e"].gain_margin - 1) > 0.1


def test_an_unstable_loop_has_the_poles_of_the_law_linearised_by_hand_and_no_margins():
    report = closed_loop_report(ClosedLoopSpec(controller=FACTORY,
                                               controller_kwargs={"h_k": 5.0}))
    by_hand = integral_stability(get_preset("tuned").replace(h__k=5.0), servo_tau=0.03)
    assert report["unstable"] == 2 and not by_hand.stable
    top = complex(report["eigenvalues"][0]["real"], abs(report["eigenvalues"][0]["imag"]))
    want = by_hand.eigenvalues[0]
    assert top == pytest.approx(complex(want.real, abs(want.imag)), rel=1e-6)
    assert report["margins"] == {}


def test_a_loop_not_at_rest_at_trim_is_refused_naming_the_moving_state():
    # the paper's law has no trim feed-forward: at trim its commands are not the trim's
    with pytest.raises(NotAtRest, match=r"not at rest .* dhfv_\w+/dt = "):
        closed_loop_margins(ClosedLoopSpec(preset="paper"))


def test_the_cli_prints_the_report_and_refuses_in_one_line(capsys):
    assert main(["stability", "--controller", "lqr", "--json"]) == 0
    printed = json.loads(capsys.readouterr().out)
    want = closed_loop_report(ClosedLoopSpec(controller="lqr"))
    assert printed["unstable"] == 0 and printed["neutral"] == want["neutral"]
    for loop in ("delta_e", "Phi"):
        assert printed["margins"][loop]["disk_margin"] == pytest.approx(
            want["margins"][loop]["disk_margin"], rel=1e-12)
    assert main(["stability", "--controller", "catc"]) == 0
    text = capsys.readouterr().out
    catc = closed_loop_margins(ClosedLoopSpec(controller="catc"))
    assert f"disk margin {catc['delta_e'].disk_margin:.2f}" in text
    assert "neutral mode" in text  # its integrators and estimates sit at rest
    for argv, words in ((["--controller", "aatc", "--preset", "paper"], "not at rest"),
                        (["--controller-kwarg", "h_k=1"], "needs --controller"),
                        (["--controller", "nosuch"], "unknown controller 'nosuch'")):
        with warnings.catch_warnings():
            # pytest shows libraries' DeprecationWarnings (python-control's on NumPy 2.5),
            # which a console run hides by Python's default filters
            warnings.simplefilter("ignore", DeprecationWarning)
            assert main(["stability", *argv]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and words in err[0], err


def test_the_neutral_modes_are_the_controller_states_the_loop_leaves_alone():
    """CATC at trim: each estimate N̂ is driven only at second order (a zero row of A) and
    each integrator feeds nothing back (k_i = 0, c = 0: a zero column), so each is an
    eigenvalue 0; the report's neutral count must be exactly these 10 states."""
    from hfvctl.loop.stability import closed_loop_linearisation

    spec = ClosedLoopSpec(controller="catc")
    T = closed_loop_linearisation(spec)
    labels = list(T.state_labels)
    own = [labels.index(n) for n in labels if n.startswith("controller_")]
    for k in own:
        assert (np.max(np.abs(T.A[k, :])) <= 1e-9 or np.max(np.abs(T.A[:, k])) <= 1e-9), \
            labels[k]
    assert closed_loop_report(spec)["neutral"] == len(own) == 10
