"""hfvctl.sim.disturbances: profiles, input grids and files, against hand-computed values.

The constant grid is compared with the expression the simulators use today
(SPEC 9 asks that constant inputs do not change a run), the step and the
sinusoid with their closed forms, and the noise's band limit with the
analytic spectrum of a Butterworth filter applied forward and backward.
"""

import json
import math

import numpy as np
import pytest
from scipy.integrate import quad
from scipy.signal import welch

from hfvctl.sim.disturbances import (
    DEFAULT_DT,
    BandLimitedNoise,
    Constant,
    Disturbances,
    Sinusoid,
    Step,
    dump_disturbances,
    load_disturbances,
)

# ------------------------------------------------------------ constant inputs


@pytest.mark.parametrize("d, values", [
    (Disturbances(), (0.0, 0.0, 0.0)),
    (Disturbances(d_V=Constant(0.5), d_Q=Constant(-1e-3)), (0.5, 0.0, -1e-3)),
    (Disturbances.from_constants(0.0, 1e-4, 0.0), (0.0, 1e-4, 0.0)),
])
def test_constant_grid_is_what_the_simulators_use(d, values):
    assert d.is_constant
    T, U = d.input_grid(200.0, 8000.0, 86000.0)
    # the expression of hfvctl.sim.scenarios.run for constant inputs
    T_ref = np.array([0.0, 200.0])
    U_ref = np.tile(np.array((8000.0, 86000.0, *values), float)[:, None], (1, 2))
    assert np.array_equal(T, T_ref) and np.array_equal(U, U_ref)
    assert U.dtype == np.float64 and U.shape == (5, 2)


def test_from_constants_leaves_zeros_out():
    assert Disturbances.from_constants(0.5) == Disturbances(d_V=Constant(0.5))


# -------------------------------------------------------------------- grids


def test_uniform_grid_spacing_and_last_point():
    d = Disturbances(d_V=Sinusoid(0.5, 0.05))
    T, U = d.input_grid(200.0, 8000.0, 86000.0)
    assert DEFAULT_DT == 0.01
    assert T.size == 20001 and T[0] == 0.0 and T[-1] == 200.0
    assert np.allclose(np.diff(T), 0.01, rtol=0, atol=1e-12)
    assert np.all(U[0] == 8000.0) and np.all(U[1] == 86000.0)
    assert np.all(U[3] == 0.0) and np.all(U[4] == 0.0)


def test_grid_with_horizon_not_a_multiple_of_dt():
    T = Disturbances(d_V=Sinusoid(0.5, 0.05)).grid(1.005, 0.01)
    assert T[-1] == 1.005 and T[-2] == pytest.approx(1.0, abs=1e-12)
    assert T.size == 102


@pytest.mark.parametrize("t0", [10.0, 10.005, 0.0, 37.123])
def test_step_rises_in_one_interval_starting_at_t0(t0):
    d = Disturbances(d_Q=Step(t0=t0, value=2e-3, before=-1e-3))
    T, U = d.input_grid(100.0, 8000.0, 86000.0)
    k = int(np.flatnonzero(T == t0)[0])                 # t0 is a grid point, exactly
    nxt = T[k + 1]
    assert 0.0 < nxt - t0 <= 0.01 + 1e-12
    # linear interpolation as the simulators do it: before up to t0, then a ramp
    # over [t0, next point], then the value
    tq = np.array([t0 - 0.3, t0, t0 + 0.25 * (nxt - t0), nxt, t0 + 5.0])
    tq = tq[(tq >= 0.0)]
    got = np.interp(tq, T, U[4])
    ref = [-1e-3 if t <= t0 else (-1e-3 + 3e-3 * min((t - t0) / (nxt - t0), 1.0)) for t in tq]
    assert got == pytest.approx(ref, abs=1e-15)
    assert np.all(np.diff(T) > 0)


def test_step_after_the_horizon_never_rises():
    T, U = Disturbances(d_V=Step(t0=300.0, value=1.0)).input_grid(200.0, 8000.0, 86000.0)
    assert np.all(U[2] == 0.0) and T[-1] == 200.0


# --------------------------------------------------------------- sinusoid


def test_sinusoid_values_are_the_closed_form():
    s = Sinusoid(amplitude=0.5, frequency=0.05, phase=0.3, offset=-0.1)
    T = np.array([0.0, 1.0, 5.0, 12.5, 199.99])
    ref = [-0.1 + 0.5 * math.sin(2 * math.pi * 0.05 * t + 0.3) for t in T]
    assert s.values(T) == pytest.approx(ref, abs=1e-15)


def test_sinusoid_needs_twenty_points_per_period():
    # dt = 0.01 s resolves up to 1/(20*0.01) = 5 Hz
    Disturbances(d_V=Sinusoid(1.0, 5.0)).input_grid(2.0, 8000.0, 86000.0)
    with pytest.raises(ValueError, match="d_V: Sinusoid.frequency = 6.0 Hz"):
        Disturbances(d_V=Sinusoid(1.0, 6.0)).input_grid(2.0, 8000.0, 86000.0)


# ------------------------------------------------------------------- noise

T_NOISE = np.arange(0.0, 400.0 + 0.005, 0.01)


def test_noise_rms_exact_and_zero_mean():
    v = BandLimitedNoise(rms=1e-3, cutoff=0.5, seed=7).values(T_NOISE)
    assert math.sqrt(np.mean(v * v)) == pytest.approx(1e-3, rel=1e-12)
    assert abs(np.mean(v)) < 1e-15


def test_noise_is_a_pure_function_of_its_seed():
    a = BandLimitedNoise(1e-3, 0.5, seed=7).values(T_NOISE)
    b = BandLimitedNoise(1e-3, 0.5, seed=7).values(T_NOISE)
    c = BandLimitedNoise(1e-3, 0.5, seed=8).values(T_NOISE)
    assert np.array_equal(a, b) and not np.allclose(a, c)
    # a seeded profile ignores the caller's generator
    assert np.array_equal(a, BandLimitedNoise(1e-3, 0.5, seed=7).values(
        T_NOISE, np.random.default_rng(1)))


def test_noise_is_band_limited():
    # White noise through a Butterworth low-pass of order 4, forward and backward:
    # power spectrum |H|^4 = 1/(1 + (f/fc)^8)^2. The power fractions below fc,
    # above fc/2 and above 2 fc are integrals of that (quad below) and are
    # compared with a Welch estimate (4096-point Hann segments) of one 400 s
    # record. Over seeds 0-4 the estimates sit within 2 % (below fc), 10 % (above
    # fc/2) and +25 % (above 2 fc, window leakage) of the integrals.
    v = BandLimitedNoise(1.0, 0.5, seed=3).values(T_NOISE)
    f, P = welch(v, fs=100.0, nperseg=4096)
    x = f / 0.5
    spectrum = lambda y: 1.0 / (1.0 + y**8) ** 2  # noqa: E731
    total = quad(spectrum, 0.0, np.inf)[0]
    for lo, hi, rel in ((0.0, 1.0, 0.03), (0.5, np.inf, 0.15)):
        expected = quad(spectrum, lo, hi)[0] / total
        measured = P[(x >= lo) & (x <= hi)].sum() / P.sum()
        assert measured == pytest.approx(expected, rel=rel)
    tail = quad(spectrum, 2.0, np.inf)[0] / total       # 2.3e-6
    assert 0.5 * tail < P[x > 2.0].sum() / P.sum() < 2.0 * tail


def test_unseeded_noise_draws_from_the_callers_rng_in_signal_order():
    d = Disturbances(d_V=BandLimitedNoise(0.5, 0.2), d_gamma=Sinusoid(1e-4, 0.1),
                     d_Q=BandLimitedNoise(1e-3, 0.5))
    T, U = d.input_grid(50.0, 8000.0, 86000.0, rng=np.random.default_rng(42))
    rng = np.random.default_rng(42)
    ref_V = BandLimitedNoise(0.5, 0.2).values(T, rng)     # d_V first,
    ref_Q = BandLimitedNoise(1e-3, 0.5).values(T, rng)    # then d_Q, from the same stream
    assert np.array_equal(U[2], ref_V) and np.array_equal(U[4], ref_Q)
    rng = np.random.default_rng(42)
    swapped = BandLimitedNoise(1e-3, 0.5).values(T, rng)
    assert not np.allclose(swapped, U[4])


def test_unseeded_noise_without_rng_is_an_error():
    with pytest.raises(ValueError, match="d_Q: BandLimitedNoise.seed is None"):
        Disturbances(d_Q=BandLimitedNoise(1e-3, 0.5)).input_grid(10.0, 8000.0, 86000.0)


def test_noise_on_a_grid_with_a_step_point_keeps_its_rms():
    d = Disturbances(d_V=Step(t0=3.333, value=0.2), d_Q=BandLimitedNoise(1e-3, 0.5, seed=1))
    T, U = d.input_grid(60.0, 8000.0, 86000.0)
    assert 3.333 in T
    assert math.sqrt(np.mean(U[4] ** 2)) == pytest.approx(1e-3, rel=1e-12)


def test_noise_cutoff_must_be_resolved():
    with pytest.raises(ValueError, match="cutoff = 6.0 Hz"):
        BandLimitedNoise(1.0, 6.0, seed=0).values(T_NOISE)


# ------------------------------------------------------------ profile checks


@pytest.mark.parametrize("make, match", [
    (lambda: Constant(math.nan), "Constant.value must be finite"),
    (lambda: Constant("1"), "Constant.value must be a number"),
    (lambda: Step(t0=-1.0, value=1.0), "Step.t0 must be >= 0"),
    (lambda: Step(t0=1.0, value=math.inf), "Step.value must be finite"),
    (lambda: Sinusoid(1.0, 0.0), "Sinusoid.frequency must be positive"),
    (lambda: Sinusoid(-1.0, 0.1), "Sinusoid.amplitude must be >= 0"),
    (lambda: Sinusoid(1.0, 0.1, phase=math.nan), "Sinusoid.phase must be finite"),
    (lambda: BandLimitedNoise(0.0, 0.5), "BandLimitedNoise.rms must be positive"),
    (lambda: BandLimitedNoise(1.0, -0.5), "BandLimitedNoise.cutoff must be positive"),
    (lambda: BandLimitedNoise(1.0, 0.5, seed=-3), "BandLimitedNoise.seed"),
    (lambda: BandLimitedNoise(1.0, 0.5, seed=1.5), "BandLimitedNoise.seed"),
    (lambda: Disturbances(d_V=0.5), "Disturbances.d_V must be a profile"),
])
def test_bad_profiles_rejected(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_bad_grid_arguments_rejected():
    d = Disturbances(d_V=Sinusoid(0.5, 0.05))
    for kwargs, match in ((dict(t_final=0.0), "t_final"), (dict(t_final=math.nan), "t_final"),
                          (dict(t_final=10.0, dt=-0.1), "dt"),
                          (dict(t_final=10.0, V_c=math.inf), "V_c")):
        args = {"V_c": 8000.0, "h_c": 86000.0, **kwargs}
        with pytest.raises(ValueError, match=match):
            d.input_grid(**args)


# ---------------------------------------------------------------- files

EXAMPLE = """\
[d_V]
kind = "sinusoid"
amplitude = 0.5
frequency = 0.05
[d_Q]
kind = "noise"
rms = 1e-3
cutoff = 0.5
seed = 7
"""


def test_load_example(tmp_path):
    p = tmp_path / "dist.toml"
    p.write_text(EXAMPLE)
    d = load_disturbances(p)
    assert d == Disturbances(d_V=Sinusoid(amplitude=0.5, frequency=0.05),
                             d_Q=BandLimitedNoise(rms=1e-3, cutoff=0.5, seed=7))
    assert not d.is_constant


@pytest.mark.parametrize("d", [
    Disturbances(),
    Disturbances(d_V=Constant(0.5)),
    Disturbances(d_V=Sinusoid(0.5, 0.05, phase=-1.25, offset=0.1),
                 d_gamma=Step(t0=12.5, value=1e-4, before=-2e-5),
                 d_Q=BandLimitedNoise(1e-3, 0.5)),
    Disturbances(d_Q=BandLimitedNoise(1.0 / 3.0, 0.123456789, seed=2**40)),
])
def test_toml_and_dict_round_trip(tmp_path, d):
    p = tmp_path / "d.toml"
    p.write_text(dump_disturbances(d))
    assert load_disturbances(p) == d
    assert Disturbances.from_dict(json.loads(json.dumps(d.to_dict()))) == d


@pytest.mark.parametrize("text, match", [
    ('[d_W]\nkind = "constant"\nvalue = 1.0\n', "d_W"),
    ('[d_V]\nkind = "ramp"\nvalue = 1.0\n', r"\[d_V\].*unknown kind 'ramp'"),
    ('[d_V]\nvalue = 1.0\n', r"\[d_V\].*missing key 'kind'"),
    ('[d_V]\nkind = "constant"\nvalue = 1.0\nunit = "ft"\n', r"\[d_V\].*'unit'"),
    ('[d_Q]\nkind = "step"\nvalue = 1.0\n', r"\[d_Q\].*missing key.*'t0'"),
    ('[d_V]\nkind = "sinusoid"\namplitude = nan\nfrequency = 0.1\n',
     r"\[d_V\].*amplitude must be finite"),
    ('[d_V]\nkind = "sinusoid"\namplitude = 1.0\nfrequency = -0.1\n',
     r"\[d_V\].*frequency must be positive"),
    ('[d_gamma]\nkind = "noise"\nrms = 0.0\ncutoff = 0.5\n', r"\[d_gamma\].*rms must be"),
    ('[d_gamma]\nkind = "noise"\nrms = 1.0\ncutoff = inf\n', r"\[d_gamma\].*cutoff must be"),
    ('[d_Q]\nkind = "step"\nt0 = -5.0\nvalue = 1.0\n', r"\[d_Q\].*t0 must be >= 0"),
    ('[d_Q]\nkind = "noise"\nrms = 1.0\ncutoff = 0.5\nseed = -1\n', r"\[d_Q\].*seed"),
    ('d_V = 3\n', r"\[d_V\].*must be a table"),
    ('[d_V\n', "not valid TOML"),
])
def test_bad_files_rejected_naming_file_signal_and_key(tmp_path, text, match):
    p = tmp_path / "bad_dist.toml"
    p.write_text(text)
    with pytest.raises(ValueError, match=match) as info:
        load_disturbances(p)
    assert "bad_dist.toml" in str(info.value)


def test_missing_file_named(tmp_path):
    with pytest.raises(FileNotFoundError, match="gone.toml"):
        load_disturbances(tmp_path / "gone.toml")
