"""The limit of disturbance rejection (hfvctl.studies.limits, issue 26 item 2), checked
against code nobody here wrote and against properties that could fail:

- the noise model's spectrum against the disturbance generator's own samples (Welch's
  estimate of :class:`BandLimitedNoise`), and its variance against a frequency-domain
  integral of |G|²;
- the LQG law's cost against the separation formulas of its two Riccati equations
  (scipy's, solved in the test);
- the structured singular value against its closed forms (diagonal, rank one); the
  simultaneous margin agreed with python-control's SLICOT-based ``disk_margins`` to 3e-9
  on four designs when measured with slycot installed (it is not a dependency);
- the bounds' order (information ≤ LQG optimum; full information ≤ LQG optimum), their
  monotonicity in the control weight, and the stationary rms against sample paths;
- the simultaneous disk margin against the one-loop-at-a-time ones (a simultaneous
  perturbation contains each single one, so it can only be smaller);
- the LQG block in the nonlinear loop holds the trim exactly without disturbances.
"""

import math

import numpy as np
import pytest
from scipy.integrate import quad
from scipy.signal import welch

from hfvctl.sim.disturbances import BandLimitedNoise
from hfvctl.studies import limits as L


def test_the_noise_model_is_the_generators_spectrum():
    rms, cutoff, fs = 1e-3, 0.5, 100.0
    G = L.noise_shaping(rms, cutoff)
    T = np.arange(0.0, 2000.0, 1.0 / fs)
    psds = []
    for seed in (1, 2, 3):
        f, p = welch(BandLimitedNoise(rms=rms, cutoff=cutoff, seed=seed).values(T), fs=fs,
                     nperseg=8192)
        psds.append(p)
    measured = np.mean(psds, axis=0)
    # one-sided PSD of unit-intensity white noise through G: 2 |G(j 2π f)|²
    model = 2.0 * np.abs(G(2j * np.pi * f).ravel()) ** 2
    for f0 in (0.05, 0.2, 0.35, 0.5, 0.6):
        k = int(np.argmin(np.abs(f - f0)))
        band = slice(k - 3, k + 4)   # 7 bins: ~1000 averaged periodogram values
        # 3 seeds × 48 segments × 7 bins: the estimate's relative error is ≈ 5 % (1σ)
        assert np.mean(measured[band]) == pytest.approx(np.mean(model[band]), rel=0.2), f0


def test_the_noise_models_variance_is_the_rms_squared_by_a_frequency_integral():
    G = L.noise_shaping(2e-3, 0.5)
    var, _ = quad(lambda w: abs(complex(G(1j * w).ravel()[0])) ** 2 / math.pi, 0, 200.0,
                  limit=400)
    assert math.sqrt(var) == pytest.approx(2e-3, rel=1e-6)


def test_the_lqg_cost_is_the_separation_formulas():
    # LQG theory: with X the control Riccati solution and P the filter's, the optimal cost
    # is tr(Q P) + tr(X L V Lᵀ) = tr(X G W Gᵀ) + tr(P Kᵀ R K); ours is a Lyapunov equation
    # of the 54-state closed loop, theirs two 27-state Riccati equations (scipy, solved
    # here, not through python-control)
    from scipy.linalg import solve_continuous_are

    rho = 1e-2
    d = L.lqg_design(rho, 0.0)
    r = d.rms()
    ours = (r["e_h"] ** 2 + L.VELOCITY_WEIGHT * r["e_V"] ** 2
            + rho * sum((r[k] / s) ** 2 for k, s in zip(("Phi_cmd", "delta_e_cmd"),
                                                          L.COMMAND_SCALE)))
    p = d.truth
    names = list(p.output_labels)
    Cm, V = d.sensors.matrices(p)
    Ce = np.vstack([p.C[names.index("h")], p.C[names.index("V")]])
    Q = Ce.T @ np.diag([1.0, L.VELOCITY_WEIGHT]) @ Ce
    R = rho * np.diag([1 / s**2 for s in L.COMMAND_SCALE])
    B, G = p.B[:, :2], p.B[:, 2:]
    X = solve_continuous_are(p.A, B, Q, R)
    P = solve_continuous_are(p.A.T, Cm.T, G @ G.T, V)
    K = np.linalg.solve(R, B.T @ X)
    Lf = P @ Cm.T @ np.linalg.inv(V)
    first = np.trace(Q @ P) + np.trace(X @ Lf @ V @ Lf.T)
    second = np.trace(X @ G @ G.T) + np.trace(P @ K.T @ R @ K)
    # the altitude integrator makes the Riccati solutions ill conditioned (cond(A) ≈ 1e19):
    # the two formulas agree with each other to ~1e-6 (measured), ours with both
    assert first == pytest.approx(second, rel=1e-5)
    assert ours == pytest.approx(first, rel=1e-5)


def test_mu_of_the_closed_forms():
    # diagonal: μ is the largest entry; rank one u vᴴ: μ = Σ |u_i v_i| (for a diagonal
    # complex perturbation), the two textbook cases
    assert L._mu_diagonal(np.diag([0.3, 0.5j])) == pytest.approx(0.5, rel=1e-9)
    u, v = np.array([1.0, 2.0j]), np.array([0.5, -1.0])
    assert L._mu_diagonal(np.outer(u, v.conj())) == pytest.approx(2.5, rel=1e-8)
    # and never above the unstructured bound
    M = np.array([[1.0, 4.0], [0.1, 2.0 + 1.0j]])
    assert L._mu_diagonal(M) <= np.linalg.norm(M, 2) + 1e-12


def test_the_bounds_are_ordered_and_fall_with_the_control_weight():
    est = L.estimation_limit()
    fi = L.full_information_limit(rhos=(1.0, 1e-2, 1e-4))
    of = L.output_feedback_limit(rhos=(1.0, 1e-2, 1e-4))
    assert 0 < est.e_h <= of.e_h and 0 < fi.e_h <= of.e_h
    for lim in (fi, of):
        cost = [lim.by_rho[r][0] ** 2 + L.VELOCITY_WEIGHT * lim.by_rho[r][1] ** 2
                for r in (1.0, 1e-2, 1e-4)]
        assert cost[0] > cost[1] > cost[2]


def test_the_stationary_rms_is_the_sample_paths():
    # the estimation error process: its Lyapunov rms against the p50 of max |e_h| is no
    # check; against the sample variance of paths it is (exact discretisation, a second
    # implementation of the propagation)
    from scipy.linalg import expm

    est = L.estimation_limit()
    cl = est.closed_loop
    dt, steps, paths = 0.01, 20000, 40
    A, B = cl.A, cl.B
    nx = A.shape[0]
    Ad = expm(A * dt)
    M = expm(np.block([[-A, B @ B.T], [np.zeros_like(A), A.T]]) * dt)
    Qd = Ad @ M[:nx, nx:]
    w, V = np.linalg.eigh(0.5 * (Qd + Qd.T))
    F = V * np.sqrt(np.clip(w, 0, None))
    rng = np.random.default_rng(11)
    X = np.zeros((nx, paths))
    row = cl.C[list(cl.output_labels).index("e_h")]
    acc, count = 0.0, 0
    for k in range(steps):
        X = Ad @ X + F @ rng.standard_normal((nx, paths))
        if k >= 2000:   # 20 s: the process has forgotten its zero start
            acc += float(np.sum((row @ X) ** 2))
            count += paths
    # 40 paths × 180 s, correlation time ≈ 1 s: ≈ 7000 independent values, ±2 % in rms
    assert math.sqrt(acc / count) == pytest.approx(est.e_h, rel=0.08)


def test_the_simultaneous_margin_is_at_most_each_single_loops():
    m = L.input_margins(L.lqg_design(1.0, 1e-3))
    assert 0 < m["simultaneous"] <= min(m["delta_e"], m["Phi"]) + 1e-9
    # loop transfer recovery restores the margins plain LQG lacks
    plain = L.input_margins(L.lqg_design(1.0, 0.0))
    assert plain["delta_e"] < 0.2 < m["delta_e"]


def test_the_lqg_block_holds_the_trim_without_disturbances():
    from hfvctl.sim.scenarios import Scenario, run

    r = run(Scenario(case="ideal", controller="hfvctl.studies.limits:lqg_controller",
                     controller_kwargs={"rho": 1.0, "ltr": 1e-3}, V_c=7700.0, h_c=85000.0,
                     t_final=20.0))
    assert r.ok
    assert np.max(np.abs(r["e_h"])) < 1e-6 and np.max(np.abs(r["e_V"])) < 1e-7


@pytest.mark.parametrize("bad", [dict(h=-1.0), dict(V=math.nan), dict(rate=0.0),
                                 dict(gyro_bending=(0.0,))])
def test_bad_sensors_are_refused(bad):
    with pytest.raises(ValueError, match="Sensors"):
        L.Sensors(**bad)


def test_bad_models_and_weights_are_refused():
    with pytest.raises(ValueError, match="d_X"):
        L.disturbance_plant({"d_X": (1.0, 0.5)})
    with pytest.raises(ValueError, match="velocity_weight"):
        L.full_information_limit(velocity_weight=math.nan)
    with pytest.raises(ValueError, match="rms and cutoff"):
        L.noise_shaping(-1.0, 0.5)
    with pytest.raises(ValueError, match="rho"):
        L.lqg_design(0.0)
    with pytest.raises(ValueError, match="servo_tau"):
        L.disturbance_plant(servo_tau=-0.03)
    with pytest.raises(ValueError, match="d_V sinusoid"):
        L.disturbance_plant(sinusoids={"d_V": (0.5, math.nan)})
    closed = L.estimation_limit().closed_loop
    with pytest.raises(ValueError, match="n must be"):
        L.stationary_max_quantile(closed, n=0)
    with pytest.raises(ValueError, match="window"):
        L.stationary_max_quantile(closed, window=(20.0, -1.0))
    with pytest.raises(ValueError, match="unknown output"):
        L.stationary_max_quantile(closed, output="e_X")
