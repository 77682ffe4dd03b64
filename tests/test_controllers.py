"""Controller law, presets, gain signs and local stability (SPEC 5.1-5.3).

The reference for the law is tests/oracle.py (written from SPEC only); its
gain dictionaries are typed here from SPEC's numbers, not read from
hfvctl.blocks.controllers.PRESETS. The feed-forward values come from
hfvctl.model.trim.trim_cruise(7700, 85000), as the brief asks.
"""

import dataclasses
import math
import sys
from pathlib import Path

import control as ct
import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
import oracle  # noqa: E402

from hfvctl.blocks.controllers import (  # noqa: E402
    CONTROLLER_INPUTS,
    CONTROLLER_OUTPUTS,
    CONTROLLER_STATES,
    PRESETS,
    ControllerParams,
    StageGains,
    catc,
    controller_block,
    gain_signs,
    get_preset,
)
from hfvctl.loop.stability import local_stability  # noqa: E402
from hfvctl.model.params import HFVParams  # noqa: E402
from hfvctl.model.trim import trim_cruise  # noqa: E402

STAGES = ("V", "h", "gamma", "theta", "Q")
PLANT_STATES = ("V", "h", "gamma", "theta", "Q", "eta1", "eta1_dot", "eta2", "eta2_dot")
EPS = np.finfo(float).eps


@pytest.fixture(scope="module")
def trim():
    return trim_cruise(7700.0, 85000.0)


# ------------------------------------------------------------ SPEC gain sets

def _spec_gains(preset, trim):
    """Oracle G dict typed from SPEC 5.1 (paper) and 5.3 (tuned, tuned_floor)."""
    G = {"n_V": 1.0, "n_gamma": 1.0, "n_Q": -1.0,  # SPEC 5.1: g_V > 0, g_gamma > 0, g_Q < 0
         "iota_mode": "aatc", "iota0": 0.1}
    for s in STAGES:
        G.update({f"varsigma_{s}": 2.0, f"r_{s}": 0.01, f"c_{s}": 1e-4,
                  f"E_{s}": 1.0, f"iota_floor_{s}": 0.0})
    G["varsigma_V"] = 1.0
    if preset == "paper":
        G.update(k_V=1.0, k_h=2.0, k_gamma=2.0, k_theta=2.0, k_Q=2.0,
                 altitude_form="paper", Phi_ff=0.0, delta_e_ff=0.0, alpha_ff=0.0)
        return G
    G.update(k_V=1.0, k_h=0.2, k_gamma=5.0, k_theta=2.0, k_Q=15.0,   # SPEC 5.3 item 3
             altitude_form="rate",                                   # item 1
             Phi_ff=float(trim.inputs[0]), delta_e_ff=float(trim.inputs[1]),
             alpha_ff=float(trim.alpha),                             # item 2
             r_h=1e-3, E_Q=0.01)                                     # item 4
    if preset == "tuned_floor":
        for s in ("h", "gamma", "theta"):
            G[f"iota_floor_{s}"] = 0.1
    return G


def _spec_catc(G):
    """SPEC 5.2: constant iota0 = 0.1 and c = 0 in every stage."""
    G = dict(G, iota_mode="catc", iota0=0.1)
    for s in STAGES:
        G[f"c_{s}"] = 0.0
    return G


DESIGNS = [(p, c) for p in ("paper", "tuned", "tuned_floor") for c in ("aatc", "catc")]


def _design(preset, ctrl):
    return PRESETS[preset] if ctrl == "aatc" else catc(PRESETS[preset])


# --------------------------------------------------------- random test points

def _signed_log(rng, lo, hi, scale):
    """sign * 10**U(lo, hi) * scale, with exact zeros now and then."""
    if rng.random() < 0.05:
        return 0.0
    return float(rng.choice([-1.0, 1.0]) * 10.0 ** rng.uniform(lo, hi) * scale)


def _points(G, n=200, seed=20210501):
    """n (t, y, ref, xc) points; the stage errors are set directly (tiny to large,
    both signs) by placing gamma, theta, Q relative to the oracle's chi."""
    rng = np.random.default_rng(seed)
    pts = []
    for k in range(n):
        # t: 0 and 300 exactly, late times (iota ~ 1e-5), and uniform on [0, 300]
        t = (0.0, 300.0, float(rng.uniform(250.0, 300.0)))[k % 3] if k % 4 == 0 \
            else float(rng.uniform(0.0, 300.0))
        V = float(rng.uniform(7000.0, 8500.0))
        h = float(rng.uniform(84000.0, 87000.0))
        ref = {"V_ref": V - _signed_log(rng, -12, 1, 10.0),
               "h_ref": h - _signed_log(rng, -12, 1, 100.0),
               "h_ref_dot": float(rng.uniform(-20.0, 20.0))}
        xc = {}
        for s in STAGES:
            xc[f"I_{s}"] = _signed_log(rng, -6, 2, 1.0)
            xc[f"Nhat_{s}"] = 0.0 if rng.random() < 0.15 else float(rng.uniform(0.0, 5.0))
        y = {"V": V, "h": h, "gamma": 0.0, "theta": 0.0, "Q": 0.0}
        # each chi depends only on upstream states: place the state at chi + e
        for state, chi in (("gamma", "chi_gamma"), ("theta", "chi_theta"), ("Q", "chi_Q")):
            out, _ = oracle.controller(t, y, ref, xc, G)
            y[state] = out[chi] + _signed_log(rng, -12, -1, 1.0)
        pts.append((t, y, ref, xc))
    return pts


def _oracle_vectors(t, y, ref, xc, G):
    out, d = oracle.controller(t, y, ref, xc, G)
    outs = [out[n] for n in CONTROLLER_OUTPUTS[:10]] + [xc[f"Nhat_{s}"] for s in STAGES]
    return np.array(outs), np.array([d[n] for n in CONTROLLER_STATES])


def _rounding_spread(t, y, ref, xc, G, out0, d0):
    """How much the oracle itself moves when each operand moves by ~8 ulp.

    Near the relay (tiny stage error, iota -> 1e-5 at late t), the robust term
    has slope varsigma*Nhat^2/(iota*E) up to ~1e9, so two correct
    implementations that round one intermediate differently can differ by far
    more than 1e-12 relative. This spread is that conditioning floor.
    """
    spread_o, spread_d = np.zeros_like(out0), np.zeros_like(d0)
    errors = dict(zip(STAGES, out0[2:7]))

    def terms(s):  # size of the largest term of stage s (bounds its rounding)
        ehat = abs(errors[s]) / G.get(f"E_{s}", 1.0)
        return (G[f"k_{s}"] * abs(errors[s]) + G[f"varsigma_{s}"] * xc[f"Nhat_{s}"]
                + G[f"c_{s}"] * ehat * abs(xc[f"I_{s}"]))

    # magnitude of what each stage error is computed from: state, chi and the
    # terms that formed chi (cancellation inside a stage leaves their rounding)
    T_h = terms("h") if G["altitude_form"] == "paper" else \
        (abs(ref["h_ref_dot"]) + terms("h")) / y["V"]
    scale = {"V": abs(ref["V_ref"]), "h": abs(ref["h_ref"]),
             "gamma": abs(out0[7]) + T_h,
             "theta": abs(out0[8]) + abs(G["alpha_ff"]) + terms("gamma"),
             "Q": abs(out0[9]) + terms("theta")}
    for s in STAGES:
        step = 8 * EPS * (abs(y[s]) + scale[s])
        for sgn in (-1.0, 1.0):
            o, d = _oracle_vectors(t, dict(y, **{s: y[s] + sgn * step}), ref, xc, G)
            spread_o = np.maximum(spread_o, np.abs(o - out0))
            spread_d = np.maximum(spread_d, np.abs(d - d0))
    return spread_o, spread_d


@pytest.mark.parametrize("preset, ctrl", DESIGNS)
def test_block_matches_oracle(preset, ctrl, trim):
    G = _spec_gains(preset, trim)
    if ctrl == "catc":
        G = _spec_catc(G)
    block = controller_block(_design(preset, ctrl), trim=trim)
    assert tuple(block.input_labels) == CONTROLLER_INPUTS
    assert tuple(block.state_labels) == CONTROLLER_STATES
    assert tuple(block.output_labels) == CONTROLLER_OUTPUTS
    _assert_block_matches_oracle(block, G, f"{preset}/{ctrl}")


def _assert_block_matches_oracle(block, G, label, extra_tol=None):
    """The block's outputs and derivatives at the test points against the oracle: 1e-12
    relative, plus the law's own rounding-level conditioning (see _rounding_spread) as the
    floor for values near 0 / near the relay, plus ``extra_tol(xc, want)`` if given."""
    for t, y, ref, xc in _points(G):
        u = [y["V"], y["h"], y["gamma"], y["theta"], y["Q"],
             ref["V_ref"], ref["h_ref"], ref["h_ref_dot"]]
        x = [xc[n] for n in CONTROLLER_STATES]
        got_o = np.asarray(block.output(t, x, u), float)
        got_d = np.asarray(block.dynamics(t, x, u), float)
        ref_o, ref_d = _oracle_vectors(t, y, ref, xc, G)
        spr_o, spr_d = _rounding_spread(t, y, ref, xc, G, ref_o, ref_d)
        for got, want, spr, names in ((got_o, ref_o, spr_o, CONTROLLER_OUTPUTS),
                                      (got_d, ref_d, spr_d, CONTROLLER_STATES)):
            tol = 1e-12 * np.maximum(np.abs(want), np.abs(got)) + 4 * spr + 1e-300
            if extra_tol is not None:
                tol = tol + extra_tol(xc, np.maximum(np.abs(want), np.abs(got)))
            bad = np.abs(got - want) > tol
            assert not bad.any(), (
                f"{label} t={t}: "
                + ", ".join(f"{names[i]} hfvctl={got[i]!r} oracle={want[i]!r}"
                            for i in np.flatnonzero(bad)))


def _check_stages(label, t, y, ref, xc, G, o, d):
    """Every stage of hfvctl's reported outputs o / derivatives d against the oracle
    stage law applied to the error hfvctl reports for that stage."""

    def stage(s, n):
        e = o[f"e_{s}"]
        dxc = {}
        out = oracle._stage(s, e, n, t, xc, G, dxc)
        E = G.get(f"E_{s}", 1.0)
        size = (G[f"k_{s}"] * abs(e) + G[f"varsigma_{s}"] * xc[f"Nhat_{s}"]
                + G[f"c_{s}"] * abs(e / E) * abs(xc[f"I_{s}"]))
        # dI/dt = e/E and dNhat/dt = r|e/E|: one division, 1e-12 relative
        assert d[f"I_{s}"] == pytest.approx(dxc[f"I_{s}"], rel=1e-12, abs=1e-300)
        assert d[f"Nhat_{s}"] == pytest.approx(dxc[f"Nhat_{s}"], rel=1e-12, abs=1e-300)
        return out, size

    def close(got, want, size, what):
        assert abs(got - want) <= 1e-12 * max(abs(want), size) + 1e-300, (
            f"{label} t={t}: {what} hfvctl={got!r} oracle={want!r}")

    def diff_ok(e, a, b, what):
        assert abs(e - (a - b)) <= 2 * EPS * (abs(a) + abs(b)), f"{label} t={t}: {what}"

    diff_ok(o["e_V"], y["V"], ref["V_ref"], "e_V")
    diff_ok(o["e_h"], y["h"], ref["h_ref"], "e_h")
    uV, sV = stage("V", G["n_V"])
    close(o["Phi_cmd"], G["Phi_ff"] + uV, abs(G["Phi_ff"]) + sV, "Phi_cmd")
    uh, sh = stage("h", 1.0)
    if G["altitude_form"] == "rate":
        close(o["chi_gamma"], (ref["h_ref_dot"] + uh) / y["V"],
              (abs(ref["h_ref_dot"]) + sh) / y["V"], "chi_gamma")
    else:
        close(o["chi_gamma"], uh, sh, "chi_gamma")
    diff_ok(o["e_gamma"], y["gamma"], o["chi_gamma"], "e_gamma")
    ug, sg = stage("gamma", G["n_gamma"])
    close(o["chi_theta"], G["alpha_ff"] + ug, abs(G["alpha_ff"]) + sg, "chi_theta")
    diff_ok(o["e_theta"], y["theta"], o["chi_theta"], "e_theta")
    ut, st = stage("theta", 1.0)
    close(o["chi_Q"], ut, st, "chi_Q")
    diff_ok(o["e_Q"], y["Q"], o["chi_Q"], "e_Q")
    uQ, sQ = stage("Q", G["n_Q"])
    close(o["delta_e_cmd"], G["delta_e_ff"] + uQ, abs(G["delta_e_ff"]) + sQ, "delta_e_cmd")
    for s in STAGES:
        assert o[f"Nhat_{s}"] == xc[f"Nhat_{s}"]   # the estimate is passed through


@pytest.mark.parametrize("preset, ctrl", DESIGNS)
def test_block_stage_by_stage_matches_oracle(preset, ctrl, trim):
    """Well-conditioned form of the same check: feed each oracle stage the error that
    hfvctl reports for it, so no relay slope amplifies rounding from upstream.
    Tolerance 1e-12 relative to the largest term of that stage (the floor for
    outputs that are near 0 by cancellation); errors = state - reported chi to
    2 ulp of the operands (one subtraction)."""
    G = _spec_gains(preset, trim)
    if ctrl == "catc":
        G = _spec_catc(G)
    block = controller_block(_design(preset, ctrl), trim=trim)
    for t, y, ref, xc in _points(G, seed=7):
        u = [y["V"], y["h"], y["gamma"], y["theta"], y["Q"],
             ref["V_ref"], ref["h_ref"], ref["h_ref_dot"]]
        x = [xc[n] for n in CONTROLLER_STATES]
        o = dict(zip(CONTROLLER_OUTPUTS, np.asarray(block.output(t, x, u), float)))
        d = dict(zip(CONTROLLER_STATES, np.asarray(block.dynamics(t, x, u), float)))
        _check_stages(f"{preset}/{ctrl}", t, y, ref, xc, G, o, d)


def test_random_points_reach_tiny_errors_and_tiny_iota(trim):
    """The point set really exercises what the brief asks (not just easy points)."""
    G = _spec_gains("tuned", trim)
    pts = _points(G)
    e_Q = [abs(y["Q"] - oracle.controller(t, y, r, xc, G)[0]["chi_Q"]) for t, y, r, xc in pts]
    assert min(v for v in e_Q if v > 0) < 1e-9
    assert max(t for t, *_ in pts) == 300.0           # iota = 1/90000.1 ~ 1.1e-5
    assert min(t for t, *_ in pts) == 0.0             # iota = 10
    signs = {math.copysign(1.0, r["V_ref"] - y["V"]) for t, y, r, xc in pts}
    assert signs == {-1.0, 1.0}


def test_iota_law_visible_in_outputs(trim):
    """AATC output depends on t through iota(t); CATC's (constant iota, c = 0) does not,
    nor on the integrals. Checked against the hand form of the V stage."""
    u = [7710.0, 85000.0, 0.0, trim.alpha, 0.0, 7700.0, 85000.0, 0.0]  # e_V = 10 ft/s
    x = np.zeros(10)
    x[0], x[1] = 3.0, 0.5      # I_V, Nhat_V
    aatc_b = controller_block(PRESETS["tuned"], trim=trim)
    catc_b = controller_block(catc(PRESETS["tuned"]), trim=trim)
    Phi_ff = trim.inputs[0]
    for t in (0.0, 1.0, 50.0):
        iota = 1.0 / (t * t + 0.1)
        R = 0.25 * 10.0 / math.sqrt(0.25 * 100.0 + iota**2)
        want = Phi_ff - (1.0 * 10.0 + 1.0 * R + 1e-4 * 10.0 * 3.0)   # n_V = +1, varsigma_V = 1
        assert aatc_b.output(t, x, u)[0] == pytest.approx(want, rel=1e-13)  # rounding
        Rc = 0.25 * 10.0 / math.sqrt(0.25 * 100.0 + 0.01)
        assert catc_b.output(t, x, u)[0] == pytest.approx(Phi_ff - 10.0 - Rc, rel=1e-13)
    x2 = x.copy()
    x2[0] = -40.0
    assert catc_b.output(7.0, x2, u)[0] == catc_b.output(7.0, x, u)[0]  # c = 0: I unused


# ------------------------------------------------------------------ presets

@pytest.mark.parametrize("preset", ["paper", "tuned", "tuned_floor"])
def test_catc_definition(preset):
    """SPEC 5.2: same structure and gains, constant iota = 0.1, c = 0 in every stage."""
    base = PRESETS[preset]
    c = catc(base)
    assert c.iota_law == "constant" and c.iota0 == 0.1
    for s in STAGES:
        assert c.stage(s).c == 0.0
        assert dataclasses.replace(c.stage(s), c=base.stage(s).c) == base.stage(s)
    assert (c.altitude_form, c.feedforward) == (base.altitude_form, base.feedforward)
    assert get_preset(preset, "catc") == c
    assert get_preset(preset) == base == get_preset(preset, "aatc")
    assert catc(base, iota0=0.3).iota0 == 0.3


@pytest.mark.parametrize("preset, ctrl", DESIGNS)
def test_zero_inputs_and_state_give_finite_values(preset, ctrl, trim):
    """python-control evaluates blocks at all-zero signals (V = 0 in the rate form)."""
    block = controller_block(_design(preset, ctrl), trim=trim)
    for t in (0.0, 300.0):
        assert np.all(np.isfinite(block.output(t, np.zeros(10), np.zeros(8))))
        assert np.all(np.isfinite(block.dynamics(t, np.zeros(10), np.zeros(8))))


@pytest.mark.parametrize("field, value", [
    ("k", 0.0), ("k", -1.0), ("varsigma", -0.1), ("r", -1e-3), ("c", -1e-4),
    ("error_scale", 0.0), ("k", math.nan), ("r", math.nan), ("c", math.inf),
    ("iota_floor", -0.1), ("Nhat0", -1.0),
])
def test_invalid_stage_gains(field, value):
    kwargs = {"k": 1.0, field: value}
    with pytest.raises(ValueError, match=rf"StageGains\.{field}\b"):
        StageGains(**kwargs)


def test_invalid_options_name_the_value():
    g = StageGains(k=1.0)
    stages = dict(V=g, h=g, gamma=g, theta=g, Q=g)
    with pytest.raises(ValueError, match="'sideways'"):
        ControllerParams(**stages, altitude_form="sideways")
    with pytest.raises(ValueError, match="'exponential'"):
        ControllerParams(**stages, iota_law="exponential")
    with pytest.raises(ValueError, match="'fancy'"):
        get_preset("fancy")
    with pytest.raises(ValueError, match="'pid'"):
        get_preset("tuned", "pid")
    with pytest.raises(ValueError, match="ControllerParams"):
        controller_block("tuned")


# --------------------------------------------------------------- gain signs

def _oracle_fd(P, x, u, out_state, wrt, step):
    """Central difference of oracle.plant_rhs[out_state] w.r.t. a state or input."""
    def f(dv):
        xs, us = dict(x), dict(u)
        (xs if wrt in xs else us)[wrt] += dv
        return oracle.plant_rhs(xs, us, P)[out_state]
    return (f(step) - f(-step)) / (2 * step)


def _oracle_point(trim):
    return (dict(zip(PLANT_STATES, map(float, trim.states))),
            {"Phi": float(trim.inputs[0]), "delta_e": float(trim.inputs[1])})


def test_gain_signs_at_trim(trim):
    gs = gain_signs(trim)
    assert (gs.n_V, gs.n_gamma, gs.n_Q) == (1.0, 1.0, -1.0)           # SPEC 5.1
    assert math.copysign(1.0, gs.g_Q) == math.copysign(1.0, HFVParams().c_e)
    P = oracle.default_params()
    x, u = _oracle_point(trim)
    a = trim.alpha
    rho = P["rho0"]  # h = h0
    qbar = 0.5 * rho * 7700.0**2
    b = P["beta"]
    # Hand derivation from SPEC 2 (psi = 0): dQdot/d(delta_e) = qbar S cbar c_e / Iyy;
    # dVdot/dPhi = cos(alpha) (b1 a^3 + b3 a^2 + b5 a + b7) / m. Both are exact
    # (Qdot, Vdot affine in delta_e, Phi), so only the FD rounding of hfvctl's
    # linearisation remains: 1e-8 relative.
    assert gs.g_Q == pytest.approx(qbar * P["S"] * P["cbar"] * P["c_e"] / P["Iyy"], rel=1e-8)
    dTdPhi = b[0] * a**3 + b[2] * a**2 + b[4] * a + b[6]
    assert gs.g_V == pytest.approx(math.cos(a) * dTdPhi / P["m"], rel=1e-8)
    # d(gammadot)/d(theta) is nonlinear in alpha: compare with the oracle's central
    # difference; hfvctl's forward difference (step 1e-6 rad) has truncation
    # error ~1e-6 * f''/f' , so 1e-4 relative.
    assert gs.g_gamma == pytest.approx(_oracle_fd(P, x, u, "gamma", "theta", 1e-6), rel=1e-4)
    assert gs.g_gamma > 0


def test_flipping_c_e_flips_n_Q(trim):
    """No trim exists with c_e > 0 on this model (fsolve over a grid of guesses finds
    none within |alpha| < 20 deg, 0 <= Phi <= 1.5), so, as the brief allows, compare
    with the sign of the oracle's finite-difference dQdot/d(delta_e) at the trim
    point for the modified model."""
    flipped = HFVParams().replace(c_e=+1.2897)
    with pytest.raises(ValueError, match="no trim"):
        trim_cruise(7700.0, 85000.0, flipped)
    tr = dataclasses.replace(trim, params=flipped)
    gs = gain_signs(tr)
    P = dict(oracle.default_params(), c_e=+1.2897)
    x, u = _oracle_point(trim)
    fd = _oracle_fd(P, x, u, "Q", "delta_e", 1e-4)   # affine in delta_e: exact up to rounding
    assert fd > 0
    assert gs.n_Q == 1.0 == math.copysign(1.0, fd)
    assert gs.g_Q == pytest.approx(fd, rel=1e-8)
    assert (gs.n_V, gs.n_gamma) == (1.0, 1.0)   # c_e does not enter g_V or g_gamma


# ---------------------------------------------------------- local stability

def _oracle_proportional_eigs(G, trim):
    """Eigenvalues of the oracle plant under the oracle law with Nhat = 0, I = 0
    (robust and |int e| terms vanish), references at trim, by central differences
    at the trim state (the law's own command there: no feed-forward in 'paper')."""
    P = oracle.default_params()
    x0 = np.array(trim.states, float)
    ref = {"V_ref": x0[0], "h_ref": x0[1], "h_ref_dot": 0.0}
    xc = {f"{n}_{s}": 0.0 for s in STAGES for n in ("I", "Nhat")}

    def f(x):
        xs = dict(zip(PLANT_STATES, x))
        out, _ = oracle.controller(0.0, xs, ref, xc, G)
        d = oracle.plant_rhs(xs, {"Phi": out["Phi_cmd"], "delta_e": out["delta_e_cmd"]}, P)
        return np.array([d[n] for n in PLANT_STATES])

    J = np.zeros((9, 9))
    for j in range(9):
        hj = 1e-6 * max(1.0, abs(x0[j]))
        e = np.zeros(9)
        e[j] = hj
        J[:, j] = (f(x0 + e) - f(x0 - e)) / (2 * hj)
    return np.linalg.eigvals(J)


def _closest(eigs, target):
    return eigs[np.argmin(np.abs(eigs - target))]


def test_paper_preset_locally_unstable(trim):
    ls = local_stability("paper")
    assert not ls.stable
    real_unstable = sorted(e.real for e in ls.unstable)
    assert len(real_unstable) == 2
    # SPEC 5.1: "near +35.7 and +3.4": 1.5 units of the last printed digit. Without
    # feed-forward the trim state is not an equilibrium of the paper loop, so the
    # poles depend on the linearisation point: at the law's own command
    # (Phi = 0, delta_e = 4 alpha*) the oracle gives +35.60 / +3.43, with the
    # feedback added to the trim inputs +35.79 / +3.26; SPEC's pair lies between.
    assert real_unstable[1] == pytest.approx(35.7, abs=0.15)
    assert real_unstable[0] == pytest.approx(3.4, abs=0.15)
    # Independent: the oracle's central-difference linearisation. hfvctl uses
    # python-control's forward difference (step 1e-6): ~1e-3 relative at most.
    ref = _oracle_proportional_eigs(_spec_gains("paper", trim), trim)
    for lam in ls.eigenvalues:
        assert abs(lam - _closest(ref, lam)) <= 1e-3 * abs(lam) + 1e-6


def test_tuned_preset_locally_stable_with_spec_poles(trim):
    ls = local_stability("tuned")
    assert ls.stable
    assert np.all(ls.eigenvalues.real < 0)
    real_poles = np.sort(ls.eigenvalues[np.abs(ls.eigenvalues.imag) < 1e-9].real)
    # SPEC 5.3: -30.9 (V), -12.2 (Q), -1.43 (theta), -0.60 (gamma), -0.29 (h);
    # tolerance one unit of SPEC's last printed digit.
    spec = [(-30.9, 0.1), (-12.2, 0.1), (-1.43, 0.01), (-0.60, 0.01), (-0.29, 0.01)]
    assert len(real_poles) == 5
    for got, (want, tol) in zip(real_poles, spec):
        assert got == pytest.approx(want, abs=tol)
    # the remaining four are the open-loop flexible modes (psi = 0 decouples them):
    # -zeta w +- j w sqrt(1 - zeta^2), w = 21.6, 50.5, zeta = 0.02 (SPEC 2).
    cplx = ls.eigenvalues[np.abs(ls.eigenvalues.imag) >= 1e-9]
    for w in (21.6, 50.5):
        lam = complex(-0.02 * w, w * math.sqrt(1 - 0.02**2))
        assert abs(_closest(cplx, lam) - lam) < 1e-6 * w
    # oracle central differences; forward-difference error in hfvctl ~1e-3 relative
    # on the slow poles (measured 7e-4 for the h pole).
    ref = _oracle_proportional_eigs(_spec_gains("tuned", trim), trim)
    for lam in ls.eigenvalues:
        assert abs(lam - _closest(ref, lam)) <= 2e-3 * abs(lam)


# ------------------------------------------- linear integral term (k_i) and robust

def _robust_gains(trim):
    """Oracle G of the 'robust' preset, typed from its documented values."""
    G = _spec_gains("tuned_floor", trim)
    G.update(k_V=1.5, k_h=0.5, k_gamma=15.0, k_theta=3.0, k_Q=25.0, iota_floor_Q=0.1,
             ki_V=15.0, ki_h=0.2, ki_gamma=10.0)
    return G


def _oracle_stage_with_ki(original):
    """oracle._stage plus the option's term: out -= n k_i I (k_i from G, default 0)."""
    def stage(s, e, n, t, xc, G, dxc):
        return original(s, e, n, t, xc, G, dxc) - n * G.get("ki_" + s, 0.0) * xc["I_" + s]
    return stage


@pytest.mark.parametrize("ctrl", ["aatc", "catc"])
def test_robust_block_matches_oracle_with_integral_term(ctrl, trim, monkeypatch):
    monkeypatch.setattr(oracle, "_stage", _oracle_stage_with_ki(oracle._stage))
    G = _robust_gains(trim)
    if ctrl == "catc":
        G = _spec_catc(G)
    block = controller_block(_design("robust", ctrl), trim=trim)

    def ki_rounding(xc, size):
        # the k_i I terms enter each chi: allow their rounding too
        ki_size = max(G.get(f"ki_{s}", 0.0) * abs(xc[f"I_{s}"]) for s in STAGES)
        return 64 * EPS * ki_size * np.maximum(1.0, size)

    _assert_block_matches_oracle(block, G, f"robust/{ctrl}", ki_rounding)


def test_integral_term_is_linear_in_I_of_its_stage(trim):
    """Φ_cmd moves by exactly −n_V k_i,V ΔI_V when I_V moves (V stage alone)."""
    from hfvctl.blocks.controllers import controller_law, resolve_controller

    d = PRESETS["robust"].replace(V__c=0.0)
    C = resolve_controller(d, trim=trim)
    x = trim.states
    base = np.zeros(10)
    o0, _ = controller_law(5.0, x[0] + 0.3, x[1], x[2], x[3], x[4], x[0], x[1], 0.0, base, C)
    xc = base.copy()
    xc[0] = 0.25
    o1, _ = controller_law(5.0, x[0] + 0.3, x[1], x[2], x[3], x[4], x[0], x[1], 0.0, xc, C)
    assert o1[0] - o0[0] == pytest.approx(-C.n[0] * 15.0 * 0.25, rel=1e-12)
    assert o1[1] == o0[1]                      # δe does not see I_V


# ------------------------------------------------ trim feed-forward schedule

def test_trim_schedule_fits_the_trim(trim):
    from hfvctl.blocks.controllers import _scheduled, trim_schedule

    V0, h0, cP, cd, ca = trim_schedule(trim)
    assert (V0, h0) == (7700.0, 85000.0)
    for V, h in ((8000.0, 86000.0), (7400.0, 84300.0), (7900.0, 85500.0)):
        tr = trim_cruise(V, h)
        dV, dh = V - V0, h - h0
        # measured fit errors within the grid: ≤ 2.2e-5 (Φ), 5.4e-5 rad (δe), 1.3e-5 rad (α)
        assert _scheduled(trim.inputs[0], cP, dV, dh) == pytest.approx(tr.inputs[0], abs=5e-5)
        assert _scheduled(trim.inputs[1], cd, dV, dh) == pytest.approx(tr.inputs[1], abs=1e-4)
        assert _scheduled(trim.alpha, ca, dV, dh) == pytest.approx(tr.alpha, abs=2e-5)


def test_scheduled_feedforward_follows_the_reference(trim):
    from hfvctl.blocks.controllers import controller_law, resolve_controller

    fixed = PRESETS["tuned"]
    sched = fixed.replace(feedforward_schedule="reference")
    Cf, Cs = resolve_controller(fixed, trim=trim), resolve_controller(sched, trim=trim)
    assert Cs.ff_scheduled == 1.0 and Cf.ff_scheduled == 0.0
    x, xc = trim.states, np.zeros(10)
    # at the schedule's centre the commands are the initial trim's, bit for bit
    args = (x[0], x[1], x[2], x[3], x[4], x[0], x[1], 0.0, xc)
    assert controller_law(3.0, *args, Cs)[0] == controller_law(3.0, *args, Cf)[0]
    # at the reference (8000, 86000), with the vehicle there and trimmed, the
    # feed-forward is that trim (to the fit's accuracy) and the errors are zero
    tr = trim_cruise(8000.0, 86000.0)
    y = tr.states
    out, _ = controller_law(3.0, y[0], y[1], y[2], y[3], y[4], y[0], y[1], 0.0, xc, Cs)
    assert out[0] == pytest.approx(tr.inputs[0], abs=5e-5)
    assert out[8] == pytest.approx(tr.alpha, abs=2e-5)        # chi_theta = alpha*
    # δe also carries the θ and Q stages' answer to the α fit error (≈ 1e-5 rad):
    # k_Q k_θ · 1e-5 ≈ 3e-4 rad
    assert out[1] == pytest.approx(tr.inputs[1], abs=1e-3)


def test_schedule_needs_a_schedule(trim):
    from hfvctl.blocks.controllers import controller_constants

    with pytest.raises(ValueError, match="schedule"):
        controller_constants(PRESETS["tuned"].replace(feedforward_schedule="reference"),
                             gain_signs(trim), (0.27, 0.22, 0.03))


# --------------------------------------------- linear part with integrators

def test_integral_stability_equals_local_stability_without_ki():
    from hfvctl.loop.stability import integral_stability

    a = np.sort_complex(local_stability("tuned").eigenvalues)
    b = np.sort_complex(integral_stability("tuned").eigenvalues)
    assert np.allclose(a, b, rtol=1e-6, atol=1e-9)


def test_integral_stability_adds_the_integral_states():
    from hfvctl.loop.stability import integral_stability

    st = integral_stability("robust", servo_tau=0.03)
    assert st.system.state_labels[9:] == ["I_V", "I_h", "I_gamma", "Phi_servo",
                                          "delta_e_servo"]
    assert st.stable
    ev = st.eigenvalues
    # documented in PRESETS['robust']: slowest pair -0.31 ± 0.34j, then -0.69 ± 1.23j
    assert np.min(np.abs(ev - complex(-0.31, 0.34))) < 0.01
    assert np.min(np.abs(ev - complex(-0.69, 1.23))) < 0.01


def test_loop_margins():
    import warnings

    from hfvctl.loop.stability import loop_margins

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        m = loop_margins("robust", "delta_e", servo_tau=0.03)
        assert m.disk_margin == pytest.approx(1.04, abs=0.01)
        lo, hi = m.disk_gain_margin
        assert lo < 1.0 < hi
        assert loop_margins("robust", "Phi", servo_tau=0.03).disk_margin == pytest.approx(
            0.66, abs=0.01)
        mh = loop_margins("robust", "h", servo_tau=0.03)
        assert mh.disk_margin == pytest.approx(0.70, abs=0.01)
        assert 0.5 < mh.gain_crossover < 1.0
        # the h break with k_h alone (tuned): L(s) = k_h P(s)
        assert loop_margins("tuned", "h").gain_crossover == pytest.approx(0.165, abs=0.005)
    with pytest.raises(ValueError, match="rate-form"):
        loop_margins("paper", "h")
    with pytest.raises(ValueError, match="loop"):
        loop_margins("tuned", "bogus")


@pytest.mark.parametrize("preset_file", ["tune_a_margin_stage2_preset.toml",
                                         "tune_a_margin_preset.toml"])
def test_margins_where_the_polynomial_method_warns_match_the_frequency_response(preset_file):
    """For these tuned designs python-control's polynomial route warned on every
    ``hfvctl stability`` (numpy overflow in the crossing polish; scipy's BadCoefficients
    on stripping rounding-noise numerator terms). The margins must still be those read
    off a dense frequency response, and no warning escapes."""
    import warnings

    from hfvctl.blocks.controllers import load_preset
    from hfvctl.loop.stability import SERVO_TAU, loop_margins

    design = load_preset(Path(__file__).parents[1] / "analysis" / "results" / preset_file)
    from scipy.signal import BadCoefficients

    with warnings.catch_warnings():
        # the two warnings this is about (not a library's DeprecationWarning on a newer
        # NumPy, which is not ours to fix)
        warnings.simplefilter("error", RuntimeWarning)
        warnings.simplefilter("error", BadCoefficients)
        m = loop_margins(design, "h", servo_tau=SERVO_TAU)
    gm, pm, _, wpc, wgc, _ = ct.stability_margins(
        ct.frd(m.loop_transfer, np.logspace(-3, 3, 20000)))
    # the frd crossings are interpolated between grid points 3e-4 decades apart
    assert m.gain_margin == pytest.approx(gm, rel=1e-3)
    assert m.phase_margin == pytest.approx(pm, rel=1e-3)
    assert m.phase_crossover == pytest.approx(wpc, rel=1e-3)
    assert m.gain_crossover == pytest.approx(wgc, rel=1e-3)
