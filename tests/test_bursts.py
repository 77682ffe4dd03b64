"""SPEC 10 bursts and chattering (hfvctl.sim.metrics), on signals whose figures are known.

Expected values are derived by hand: the total variation of a sine over whole
periods sampled at its extrema is 4A per period, its largest sample-to-sample
step A·sin(ω·dt), a constant plus isolated spikes of height H has 2 jumps of
exactly H per spike; the real-run check uses the SPEC 10 statement that the
nominal tuned runs have zero jumps.
"""

import json
import math

import numpy as np
import pytest

from hfvctl.sim.metrics import (
    CHATTER_THRESHOLDS,
    burst_metrics,
    burst_windows,
    chattering_verdict,
    compute_metrics,
)

DT = 0.05  # the default 20 Hz output grid
J_DE = math.radians(0.5)


def _grid(t_end):
    return np.arange(0.0, t_end + DT / 2, DT)


# ------------------------------------------------------------ burst_metrics


@pytest.mark.parametrize("A, f", [(0.01, 0.05), (0.05, 0.1), (2e-4, 0.5)])
def test_slow_sine(A, f):
    # [20, 220] holds 200 f whole periods; the extrema (t = (1/4 + k/2)/f) are grid
    # points, so the sampled total variation is the continuous one, 4 A f per second.
    # The rate reverses at each extremum: 2f per second. Largest step between
    # samples: 2A|cos(w t_mid)| sin(w dt/2) with t_mid = dt/2 off a zero crossing,
    # i.e. A sin(w dt). All below J = 8.7e-3 rad (A w dt <= 1.6e-3 rad).
    t = _grid(240.0)
    w = 2 * math.pi * f
    fig = burst_metrics(t, A * np.sin(w * t), (20.0, 220.0), J_DE)
    assert fig["total_variation_per_s"] == pytest.approx(4 * A * f, rel=1e-9)
    assert fig["sign_changes_per_s"] == pytest.approx(2 * f, abs=1e-12)
    assert fig["jumps"] == 0
    assert fig["max_jump"] == pytest.approx(A * math.sin(w * DT), rel=1e-9)


def test_constant_signal_is_all_zero():
    t = _grid(100.0)
    fig = burst_metrics(t, np.full_like(t, 0.2181), (20.0, 70.0), J_DE)
    assert fig == {"sign_changes_per_s": 0.0, "total_variation_per_s": 0.0, "jumps": 0,
                   "max_jump": 0.0}
    v = chattering_verdict(t, {n: np.full_like(t, 0.27) for n in CHATTER_THRESHOLDS})
    assert v["detected"] is False and v["reason"] == "none" and v["flags"] == []


def test_spikes_on_a_constant_are_counted_exactly():
    # k single-sample spikes of height H on a constant: each gives two steps of
    # exactly H (up, down) -> 2k jumps, max_jump the largest H, total variation
    # 2 sum(H). Spikes of 0.9 J are below the threshold and only add to the total
    # variation; 1.1 J is above it.
    t = _grid(100.0)
    u = np.full_like(t, 0.2)
    big = {450: 3.0 * J_DE, 613: 1.1 * J_DE, 800: 1.1 * J_DE, 1201: 2.0 * J_DE,
           1333: 1.5 * J_DE}                  # t = 22.5, 30.65, 40, 60.05, 66.65 s
    small = [500, 1000]
    for k, H in big.items():
        u[k] += H
    u[small] -= 0.9 * J_DE
    fig = burst_metrics(t, u, (20.0, 70.0), J_DE)
    assert fig["jumps"] == 2 * len(big)
    assert fig["max_jump"] == pytest.approx(3.0 * J_DE, rel=1e-12)
    tv = 2 * sum(big.values()) + 2 * len(small) * 0.9 * J_DE
    assert fig["total_variation_per_s"] == pytest.approx(tv / 50.0, rel=1e-12)


def test_spikes_on_a_slow_sine():
    # on a smooth base the steps at a spike are H plus/minus the base's own step,
    # at most A sin(w dt): max_jump is within that of H.
    t = _grid(120.0)
    A, w = 0.01, 2 * math.pi * 0.05
    u = A * np.sin(w * t)
    spikes = [700, 1111, 1999]
    H = 0.28                                  # the 0.28 rad bursts of SPEC 9
    u[spikes] += H
    fig = burst_metrics(t, u, (20.0, 120.0), J_DE)
    assert fig["jumps"] == 6
    assert abs(fig["max_jump"] - H) <= A * math.sin(w * DT) * (1 + 1e-9)


def test_burst_metrics_rejects_bad_arguments():
    t = _grid(10.0)
    with pytest.raises(ValueError, match="window"):
        burst_metrics(t, np.zeros_like(t), (5.0, 5.0), 0.1)
    with pytest.raises(ValueError, match="jump_threshold"):
        burst_metrics(t, np.zeros_like(t), (0.0, 5.0), 0.0)
    with pytest.raises(ValueError, match="non-finite"):
        burst_metrics(t, np.full_like(t, np.nan), (0.0, 5.0), 0.1)
    with pytest.raises(ValueError, match="equal length"):
        burst_metrics(t, np.zeros(3), (0.0, 5.0), 0.1)


# ---------------------------------------------------------------- windows


@pytest.mark.parametrize("t_end, windows", [
    (200.0, [(20, 70), (70, 120), (120, 170), (170, 200)]),
    (180.0, [(20, 70), (70, 120), (120, 170), (170, 180)]),      # 10 s tail: own window
    (175.0, [(20, 70), (70, 120), (120, 175)]),                  # 5 s tail: merged
    (170.0, [(20, 70), (70, 120), (120, 170)]),
    (70.0, [(20, 70)]),
    (25.0, [(20, 25)]),                                          # short run: one window
    (20.0, []),
    (600.0, [(20 + 50 * k, 70 + 50 * k) for k in range(11)] + [(570, 600)]),
])
def test_burst_windows(t_end, windows):
    assert burst_windows(t_end) == [(float(a), float(b)) for a, b in windows]


@pytest.mark.parametrize("k, window", [(1399, "20-70"), (1400, "70-120")])
def test_a_jump_on_a_window_edge_is_counted_once(k, window):
    # a step between samples k and k+1: k = 1399 is 69.95 -> 70 (first window),
    # k = 1400 is 70 -> 70.05 (second)
    t = _grid(200.0)
    u = np.where(np.arange(t.size) > k, 0.5, 0.0)
    v = chattering_verdict(t, {"Phi": u})
    jumps = {w: fig["jumps"] for w, fig in v["signals"]["Phi"]["windows"].items()}
    assert jumps == {w: int(w == window) for w in ("20-70", "70-120", "120-170", "170-200")}
    assert v["signals"]["Phi"]["totals"]["jumps"] == 1
    assert v["detected"] and v["reason"] == (
        f"Phi: 1 jumps > 0.01 in [{window.replace('-', ', ')}] s, largest 0.5")


# ------------------------------------------------------------------ verdict


def test_thresholds_are_the_spec_values():
    for name in ("delta_e_cmd", "delta_e"):
        assert CHATTER_THRESHOLDS[name]["jump"] == math.radians(0.5)
    for name in ("Phi_cmd", "Phi"):
        assert CHATTER_THRESHOLDS[name]["jump"] == 0.01
    assert all(th["jumps"] == 0 for th in CHATTER_THRESHOLDS.values())


def _dither(A, t):
    # 5 Hz sine on the 20 Hz grid: samples 0, A, 0, -A, ... (TV 4A per period,
    # rate reversing twice per period: 10 per second)
    return A * np.sin(2 * math.pi * 5.0 * t)


@pytest.mark.parametrize("A_deg, flagged, figure", [
    (1e-4, False, None),             # SPEC 5.3-like: 10 reversals/s, TV 0.002 deg/s
    (0.01, False, None),             # TV 0.2 deg/s, below the 0.25 deg/s gate
    (0.02, True, "sign_changes_per_s"),  # TV 0.4 deg/s: gate passed, TV limit (1) not
    (0.1, True, "total_variation_per_s"),  # TV 2 deg/s > 1 deg/s; no jump (0.1 < 0.5)
])
def test_fast_oscillation_flags_only_with_total_variation(A_deg, flagged, figure):
    t = _grid(100.0)
    de = 0.2 + _dither(math.radians(A_deg), t)
    v = chattering_verdict(t, {"delta_e": de})
    fig = v["signals"]["delta_e"]["windows"]["20-70"]
    assert fig["total_variation_per_s"] == pytest.approx(4 * math.radians(A_deg) * 5.0,
                                                         rel=1e-6)
    assert fig["sign_changes_per_s"] == pytest.approx(10.0, abs=0.05)
    assert fig["jumps"] == 0
    assert v["detected"] is flagged
    if flagged:
        assert {f["figure"] for f in v["flags"]} >= {figure}
        assert v["reason"].startswith("delta_e: ")
        assert "[20, 70] s" in v["reason"] and "(flagged in 2 of 2 windows)" in v["reason"]
    else:
        assert v["reason"] == "none"


def test_reason_names_jumps_in_degrees():
    t = _grid(200.0)
    de = np.full_like(t, 0.2)
    de[np.arange(1000, 1100, 3)] += math.radians(3.1)   # 34 spikes at t in [50, 55]
    v = chattering_verdict(t, {"delta_e_cmd": de, "Phi": np.full_like(t, 0.27)})
    assert v["reason"] == "delta_e_cmd: 68 jumps > 0.5 deg in [20, 70] s, largest 3.1 deg"
    assert v["signals"]["Phi"]["totals"]["jumps"] == 0


def test_unknown_signal_rejected():
    t = _grid(100.0)
    with pytest.raises(ValueError, match="alpha"):
        chattering_verdict(t, {"alpha": np.zeros_like(t)})


# ----------------------------------------------------------- compute_metrics


class _Solver:
    method, rtol = "LSODA", 1e-8


class _Scenario:
    solver = _Solver()


class _Result:
    """The SimulationResult attributes compute_metrics reads, with synthetic signals."""

    def __init__(self, spike_at=None):
        self.t = _grid(200.0)
        t = self.t
        self.signals = {"e_V": np.exp(-t), "e_h": np.zeros_like(t),
                        "Phi": np.full_like(t, 0.27), "Phi_cmd": np.full_like(t, 0.27),
                        "delta_e": 0.2 + 1e-3 * np.sin(0.05 * t),
                        "delta_e_cmd": 0.2 + 1e-3 * np.sin(0.05 * t),
                        "alpha": np.full_like(t, 0.03),
                        **{f"Nhat_{s}": np.zeros_like(t) for s in ("V", "h", "gamma",
                                                                   "theta", "Q")}}
        if spike_at is not None:
            self.signals["delta_e_cmd"][int(round(spike_at / DT))] += 0.05
        self.status, self.message = "ok", "reached t_final"
        self.diverged_at = self.diverged_signal = None
        self.backend, self.wall_time, self.solver_stats = "fast", 1.0, {}
        self.scenario = _Scenario()

    def __getitem__(self, name):
        return self.signals[name]


def _leaves(x):
    if isinstance(x, dict):
        for v in x.values():
            yield from _leaves(v)
    elif isinstance(x, list):
        for v in x:
            yield from _leaves(v)
    else:
        yield x


def test_compute_metrics_reports_bursts_and_keeps_old_keys():
    m = compute_metrics(_Result(spike_at=150.0))
    assert m["chattering"]["detected"] is True
    assert m["chattering"]["reason"].startswith("delta_e_cmd: 2 jumps > 0.5 deg in [120, 170]")
    assert m["bursts"]["signals"]["delta_e_cmd"]["totals"]["jumps"] == 2
    assert m["bursts"]["windows"] == [[20.0, 70.0], [70.0, 120.0], [120.0, 170.0],
                                      [170.0, 200.0]]
    # the existing entries are still there
    assert m["chattering"]["window"] == [150.0, 200.0]
    assert set(m["chattering"]) >= {"delta_e_cmd", "Phi_cmd", "delta_e", "Phi"}
    assert all(type(v) in (float, int, bool, str) for v in _leaves(m["bursts"]))
    json.dumps(m["bursts"], allow_nan=False)
    clean = compute_metrics(_Result())
    assert clean["chattering"]["detected"] is False and clean["chattering"]["reason"] == "none"


# ------------------------------------------------------------- real runs


@pytest.mark.parametrize("case", ["ideal", "deadzone", "hysteresis"])
@pytest.mark.parametrize("controller", ["aatc", "catc"])
def test_nominal_tuned_runs_do_not_chatter(case, controller):
    # SPEC 10: the nominal tuned runs have zero jumps (and are not flagged)
    from hfvctl.sim.scenarios import Scenario, run

    r = run(Scenario(case=case, controller=controller, preset="tuned", t_final=200.0),
            backend="fast")
    assert r.ok, r.message
    m = compute_metrics(r)
    for name, sig in m["bursts"]["signals"].items():
        assert sig["totals"]["jumps"] == 0, (name, sig["totals"])
        assert sig["totals"]["total_variation_per_s"] > 0.0  # measured a moving signal
    assert m["chattering"]["detected"] is False, m["chattering"]["reason"]
    assert m["chattering"]["reason"] == "none"

