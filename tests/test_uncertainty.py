"""hfvctl.studies.dispersions: SPEC 9 dispersions, checked against values computed here.

References are independent of the module: the SPEC 9 table is typed again
below from the SPEC, the expected sample values are recomputed from a
second generator built the other way SPEC 9 allows (``SeedSequence(s).spawn``),
and the statistics of the truncated normal are the closed-form ones.
"""

import dataclasses
import math

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

import numpy as np
import pytest
from scipy.stats import norm

from hfvctl.blocks.actuators import (
    CASE1_DEADZONE,
    CASE2_HYSTERESIS,
    BoucWenParams,
    DeadZoneParams,
    case_actuators,
)
from hfvctl.model.params import HFVParams
from hfvctl.studies.dispersions import (
    Dispersion,
    DispersionSpec,
    Sample,
    apply_actuator_overrides,
    dispersion_from_dict,
    dump_dispersion,
    load_dispersion,
    parse_dispersion,
    sample_from_columns,
    sample_generator,
    spec_at_level,
)

# SPEC 9 "Dispersion groups and default spreads", typed from the SPEC: spread / L.
AERO = ["CL_a", "CL_de", "CL_0", "CD_a2", "CD_a", "CD_de2", "CD_de", "CD_0",
        "CM_a2", "CM_a", "CM_0", "c_e"]
SPEC9 = {**{n: 1.0 for n in AERO}, "beta": 1.0, "m": 0.5, "Iyy": 0.5, "rho0": 0.5,
         "hs": 0.25, "omega1": 0.5, "omega2": 0.5, "zeta1": 1.0, "zeta2": 1.0,
         **{f"{s}.{f}": 2.0 for s in ("Phi", "delta_e")
            for f in ("u_a", "u_b", "k_r", "k_l", "a", "b", "c", "omega")}}


def _spawned(seed, index):
    """The generator SPEC 9 names: SeedSequence(seed).spawn(n)[index]."""
    return np.random.default_rng(np.random.SeedSequence(seed).spawn(index + 1)[index])


def _actuator_nominal(name):
    signal, fld = name.split(".")
    source = CASE1_DEADZONE if fld in ("u_a", "u_b", "k_r", "k_l") else CASE2_HYSTERESIS
    return getattr(source[signal], fld)


# ------------------------------------------------------------------ seeding


@pytest.mark.parametrize("seed, index", [(0, 0), (1, 5), (12345, 99), (2**40 + 7, 3)])
def test_sample_generator_equals_spawned_child(seed, index):
    a = sample_generator(seed, index).random(16)
    b = _spawned(seed, index).random(16)
    assert np.array_equal(a, b)  # the same stream, bit for bit


def test_sample_generators_of_different_runs_differ():
    draws = {tuple(sample_generator(3, i).random(4)) for i in range(20)}
    assert len(draws) == 20


@pytest.mark.parametrize("seed, index", [(-1, 0), (0, -2), (1.5, 0), (0, True), ("3", 0)])
def test_sample_generator_rejects_bad_seed_or_index(seed, index):
    with pytest.raises(ValueError, match="seed|index"):
        sample_generator(seed, index)


# -------------------------------------------------------------- SPEC 9 table


@pytest.mark.parametrize("L", [0.05, 0.1, 0.2, 0.37])
def test_spec_at_level_is_the_spec9_table(L):
    spec = spec_at_level(L)
    assert spec.level == L
    assert set(spec.fields()) == set(SPEC9) and len(spec.fields()) == len(SPEC9)
    for d in spec.dispersions:
        assert (d.distribution, d.mode) == ("uniform", "relative")
        assert d.spread == pytest.approx(SPEC9[d.field] * L, rel=1e-15)


def test_level_zero_gives_the_nominal_exactly():
    s = spec_at_level(0.0).sample(sample_generator(11, 4))
    assert s.params == HFVParams()
    cols = s.columns()
    assert cols["param.m"] == 300.0 and cols["param.beta_8"] == HFVParams().beta[7]
    for name, value in cols.items():
        parts = name.split(".")
        if len(parts) == 3:
            assert value == _actuator_nominal(f"{parts[1]}.{parts[2]}")


@pytest.mark.parametrize("L", [-0.01, math.nan, math.inf, 0.5, 0.7])
def test_spec_at_level_rejects_bad_levels(L):
    # 0.5: the actuators' 2L = 1 lets k_r, b, ... reach zero (and relative spreads
    # of 100 % flip signs); negative, NaN and inf are not levels.
    with pytest.raises(ValueError, match="level"):
        spec_at_level(L)


def test_spec_at_level_just_below_the_limit_is_accepted():
    assert spec_at_level(0.499).get("Phi.k_r").spread == pytest.approx(0.998)


# ----------------------------------------------------------------- sampling


@pytest.mark.parametrize("seed, index", [(2021, 0), (2021, 7), (5, 123)])
def test_uniform_relative_values_match_a_second_implementation(seed, index):
    # Recompute every value from the spawned generator: one U(-1, 1) per field in
    # table order, value = nominal * (1 + spread * z), beta with one common z.
    spec = spec_at_level(0.2)
    s = spec.sample(sample_generator(seed, index))
    rng, p = _spawned(seed, index), HFVParams()
    for d in spec.dispersions:
        z = rng.uniform(-1.0, 1.0)
        factor = 1.0 + SPEC9[d.field] * 0.2 * z
        if d.field == "beta":
            assert s.params.beta == tuple(b * factor for b in p.beta)
        elif "." in d.field:
            signal, fld = d.field.split(".")
            assert s.actuators[signal][fld] == _actuator_nominal(d.field) * factor
        else:
            assert getattr(s.params, d.field) == getattr(p, d.field) * factor
    # fields not in the table keep their nominal values
    assert (s.params.S, s.params.g, s.params.N1_a) == (p.S, p.g, p.N1_a)


def test_beta_is_scaled_by_one_common_factor():
    s = spec_at_level(0.2).sample(sample_generator(9, 1))
    ratios = np.array(s.params.beta) / np.array(HFVParams().beta)
    assert np.ptp(ratios) < 4e-16 * 2       # equal to rounding of one product each
    assert 0.8 <= ratios[0] <= 1.2 and ratios[0] != 1.0


def test_uniform_samples_fill_their_interval():
    # 300 runs of m ± 5 % (L = 0.1): all within [285, 315]; the chance that 300
    # uniform draws all miss the outer 3 % of one side is 0.97^300 ~ 1e-4.
    spec = spec_at_level(0.1)
    m = np.array([spec.sample(sample_generator(1, i)).params.m for i in range(300)])
    assert m.min() >= 285.0 and m.max() <= 315.0
    assert m.min() < 285.9 and m.max() > 314.1


def test_truncated_normal_resamples_beyond_three_sigma():
    # The reference: raw standard normals from an identical generator with |z| > 3
    # thrown away. 20000 draws see ~54 of those, so the resampling is exercised.
    d = Dispersion("m", "normal", "relative", 0.01)
    rng_a, rng_b = np.random.default_rng(77), np.random.default_rng(77)
    got = np.array([d.draw(rng_a) for _ in range(20000)])
    raw = rng_b.standard_normal(21000)
    kept = raw[np.abs(raw) <= 3.0][:20000]
    assert np.array_equal(got, kept)
    assert np.count_nonzero(np.abs(raw[:20000 + 60]) > 3.0) > 20
    # std of N(0, 1) truncated at ±3: sqrt(1 - 2*3*phi(3)/(2*Phi(3) - 1)) = 0.98658;
    # the estimate's relative standard error is 1/sqrt(2*20000) = 0.5 %: 2 % is 4 sigma.
    std = math.sqrt(1.0 - 6.0 * norm.pdf(3.0) / (2.0 * norm.cdf(3.0) - 1.0))
    assert np.std(got) == pytest.approx(std, rel=0.02)
    assert np.max(np.abs(got)) <= 3.0


def test_normal_absolute_sample_is_nominal_plus_spread_times_z():
    spec = DispersionSpec((Dispersion("CM_0", "normal", "absolute", 0.004),
                           Dispersion("psi1", "uniform", "absolute", 0.5)))
    s = spec.sample(sample_generator(4, 2))
    rng = _spawned(4, 2)
    z = rng.standard_normal()
    while abs(z) > 3.0:
        z = rng.standard_normal()
    assert s.params.CM_0 == 0.18979 + 0.004 * z
    assert s.params.psi1 == 0.0 + 0.5 * rng.uniform(-1.0, 1.0)  # nominal 0: absolute works


def test_values_do_not_depend_on_the_actuator_case():
    spec = spec_at_level(0.1)
    full = spec.sample(sample_generator(8, 3))
    by_case = {c: spec.sample(sample_generator(8, 3), actuator_case=c)
               for c in ("ideal", "deadzone", "hysteresis")}
    for s in by_case.values():
        assert s.params == full.params
    assert by_case["ideal"].actuators == {}
    for signal in ("Phi", "delta_e"):
        assert by_case["deadzone"].actuators[signal] == {
            f: full.actuators[signal][f] for f in ("u_a", "u_b", "k_r", "k_l")}
        assert by_case["hysteresis"].actuators[signal] == {
            f: full.actuators[signal][f] for f in ("a", "b", "c", "omega")}


def test_phi_deadzone_k_l_zero_stays_zero():
    s = spec_at_level(0.2).sample(sample_generator(1, 1))
    assert s.actuators["Phi"]["k_l"] == 0.0
    assert s.actuators["delta_e"]["k_l"] != 1.0


def test_sample_rejects_a_nominal_that_breaks_a_constraint():
    # valid against the default m = 300 (285..315), not against m = 10
    spec = DispersionSpec((Dispersion("m", "uniform", "absolute", 15.0),))
    with pytest.raises(ValueError, match="m must be positive"):
        spec.sample(sample_generator(0, 0), nominal=HFVParams(m=10.0))
    with pytest.raises(ValueError, match="actuator case"):
        spec.sample(sample_generator(0, 0), actuator_case="bogus")


# --------------------------------------------------------------- validation


@pytest.mark.parametrize("kwargs, match", [
    (dict(field="mass", spread=0.1), "unknown dispersion field 'mass'"),
    (dict(field="source", spread=0.1), "unknown dispersion field 'source'"),
    (dict(field="delta_e.tau", spread=0.1), "unknown dispersion field 'delta_e.tau'"),
    (dict(field="Phi_cmd.u_a", spread=0.1), "unknown dispersion field 'Phi_cmd.u_a'"),
    (dict(field="m", spread=-0.1), "spread must be >= 0"),
    (dict(field="m", spread=math.nan), "spread must be finite"),
    (dict(field="m", spread=math.inf), "spread must be finite"),
    (dict(field="m", spread="0.1"), "spread must be a number"),
    (dict(field="m", distribution="lognormal", spread=0.1), "distribution 'lognormal'"),
    (dict(field="m", mode="percent", spread=0.1), "mode 'percent'"),
    (dict(field="beta", mode="absolute", spread=10.0), "beta"),
    (dict(field="m", spread=1.0), "'m'.*1.0"),                      # uniform relative >= 1
    (dict(field="CL_a", distribution="normal", spread=0.34), "'CL_a'.*0.34"),  # 3*0.34 >= 1
])
def test_bad_dispersions_rejected(kwargs, match):
    with pytest.raises(ValueError, match=match):
        Dispersion(**kwargs)


def test_relative_spreads_just_inside_the_sign_limit_accepted():
    assert Dispersion("m", spread=0.999).bounds(300.0)[0] == pytest.approx(0.3)
    assert Dispersion("m", "normal", spread=0.333).bounds(300.0)[0] == pytest.approx(0.3)


@pytest.mark.parametrize("dispersions, match", [
    ([("m", "uniform", "absolute", 300.0)], "m must be positive"),     # 300 - 300 = 0
    ([("m", "normal", "absolute", 100.0)], "m must be positive"),      # 300 - 3*100 = 0
    ([("hs", "uniform", "absolute", 3e4)], "hs must be positive"),
    ([("zeta1", "uniform", "absolute", 0.03)], "zeta1 must be >= 0"),
    ([("delta_e.k_r", "uniform", "absolute", 1.0)], "delta_e.k_r must be positive"),
    ([("Phi.k_l", "uniform", "absolute", 0.1)], "Phi.k_l must be >= 0"),
    ([("Phi.b", "normal", "absolute", 0.34)], "Phi.b must be positive"),
    ([("delta_e.u_a", "uniform", "absolute", 0.11),
      ("delta_e.u_b", "uniform", "absolute", 0.11)], "delta_e.u_b .* <= delta_e.u_a"),
    ([("Phi.c", "uniform", "absolute", 0.36)], "Phi.c \\+ Phi.omega"),  # 0.3-0.36+0.05 < 0
    ([("m", "uniform", "relative", 0.1), ("m", "normal", "relative", 0.01)], "duplicate"),
])
def test_bad_specs_rejected(dispersions, match):
    with pytest.raises(ValueError, match=match):
        DispersionSpec(tuple(Dispersion(*d) for d in dispersions))


def test_specs_at_the_edge_of_the_constraints_accepted():
    # u_a in [0, 0.2], u_b in [-0.2, 0]: u_b <= u_a over the whole support
    DispersionSpec((Dispersion("delta_e.u_a", "uniform", "absolute", 0.1),
                    Dispersion("delta_e.u_b", "uniform", "absolute", 0.1)))
    DispersionSpec((Dispersion("Phi.c", "uniform", "absolute", 0.34),))  # c + ω >= 0.01
    DispersionSpec((Dispersion("m", "uniform", "absolute", 299.0),))


# ------------------------------------------------------------------- columns


def test_columns_names_and_values():
    s = spec_at_level(0.1).sample(sample_generator(2, 2))
    cols = s.columns()
    beta_cols = [f"param.beta_{k}" for k in range(1, 9)]
    assert [cols[c] for c in beta_cols] == list(s.params.beta)
    assert cols["param.Iyy"] == s.params.Iyy
    assert cols["param.delta_e.omega"] == s.actuators["delta_e"]["omega"]
    expected = ({f"param.{n}" for n in SPEC9 if n != "beta" and "." not in n}
                | set(beta_cols) | {f"param.{n}" for n in SPEC9 if "." in n})
    assert set(cols) == expected
    assert all(type(v) is float for v in cols.values())


@pytest.mark.parametrize("case", [None, "ideal", "deadzone", "hysteresis"])
def test_columns_round_trip_to_the_last_bit(case):
    spec = DispersionSpec(spec_at_level(0.2).dispersions
                          + (Dispersion("psi2", "normal", "absolute", 0.3),))
    s = spec.sample(sample_generator(31, 4), actuator_case=case)
    cols = s.columns()
    back = sample_from_columns({**cols, "run": 4, "e_V_200": 1e-5})  # other columns ignored
    assert back == s
    cols2 = back.columns()
    assert list(cols2) == list(cols)
    assert [v.hex() for v in cols2.values()] == [v.hex() for v in cols.values()]


def test_sample_from_columns_rejects_bad_columns():
    with pytest.raises(ValueError, match="param.mass"):
        sample_from_columns({"param.mass": 1.0})
    with pytest.raises(ValueError, match="param.beta_3"):
        sample_from_columns({f"param.beta_{k}": 1.0 for k in (1, 2, 4, 5, 6, 7, 8)})
    with pytest.raises(ValueError, match="param.m"):
        sample_from_columns({"param.m": math.nan})
    with pytest.raises(ValueError, match="m must be positive"):
        sample_from_columns({"param.m": -1.0})
    with pytest.raises(ValueError, match="u_b"):
        sample_from_columns({"param.delta_e.u_b": 0.5})   # above u_a = 0.1


def test_sample_is_a_frozen_record():
    s = Sample(HFVParams())
    assert s.columns() == {}
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.params = HFVParams(m=1.0)


# ---------------------------------------------------------- actuator overrides


def test_apply_actuator_overrides_replaces_only_the_given_fields():
    specs = case_actuators("hysteresis", servo_tau=0.05)
    out = apply_actuator_overrides(specs, {"Phi": {"a": 0.6, "u_a": 0.12},
                                           "delta_e": {"omega": 0.07}})
    assert out["Phi"].bouc_wen == BoucWenParams(a=0.6, b=1.0, c=0.3, omega=0.05, n=1.0,
                                                tau=0.05)
    assert out["Phi"].deadzone == DeadZoneParams(u_a=0.12, u_b=-0.1, k_r=1.0, k_l=0.0)
    assert out["delta_e"].bouc_wen == BoucWenParams(a=0.5, b=1.0, c=0.3, omega=0.07, n=1.0,
                                                    tau=0.05)
    assert out["delta_e"].deadzone == specs["delta_e"].deadzone
    assert out["Phi"].kind == "hysteresis" and specs["Phi"].bouc_wen.a == 0.5  # input intact


def test_overridden_deadzone_block_uses_the_new_breakpoint():
    # v = k_r (u - u_a): with u_a = 0.2 and k_r = 1.5, u = 0.25 gives 0.075
    out = apply_actuator_overrides(case_actuators("deadzone"),
                                   {"delta_e": {"u_a": 0.2, "k_r": 1.5}})
    v = out["delta_e"].block("delta_e").output(0.0, [], [0.25])[0]
    assert v == pytest.approx(0.075, rel=1e-14)


def test_sampled_overrides_apply_to_case_actuators():
    s = spec_at_level(0.1).sample(sample_generator(6, 0), actuator_case="deadzone")
    out = apply_actuator_overrides(case_actuators("deadzone"), s.actuators)
    for signal in ("Phi", "delta_e"):
        for fld, v in s.actuators[signal].items():
            assert getattr(out[signal].deadzone, fld) == v


@pytest.mark.parametrize("overrides, match", [
    ({"elevator": {"u_a": 0.1}}, "unknown signal 'elevator'"),
    ({"Phi": {"tau": 0.1}}, "unknown field.*tau"),
    ({"delta_e": {"u_b": 0.3}}, "u_b"),          # above u_a = 0.1
    ({"Phi": {"n": 0.5}}, "unknown field.*n"),
])
def test_apply_actuator_overrides_rejects_bad_overrides(overrides, match):
    with pytest.raises(ValueError, match=match):
        apply_actuator_overrides(case_actuators("deadzone"), overrides)


# ---------------------------------------------------------------- TOML files

EXAMPLE = """\
level = 0.1            # optional: start from the SPEC 9 groups at this level
[fields.m]             # override / add per field
distribution = "normal"
mode = "relative"
spread = 0.02
[fields."delta_e.u_a"]
spread = 0.2
[fields.psi1]
mode = "absolute"
spread = 0.5
"""


def test_load_dispersion_example(tmp_path):
    p = tmp_path / "disp.toml"
    p.write_text(EXAMPLE)
    spec = load_dispersion(p)
    assert spec.level == 0.1
    assert spec.get("m") == Dispersion("m", "normal", "relative", 0.02)
    assert spec.get("delta_e.u_a") == Dispersion("delta_e.u_a", "uniform", "relative", 0.2)
    assert spec.get("psi1") == Dispersion("psi1", "uniform", "absolute", 0.5)
    assert spec.fields()[-1] == "psi1"                       # added at the end
    assert spec.fields()[:37] == spec_at_level(0.1).fields()  # overrides keep their place
    assert spec.get("hs") == Dispersion("hs", spread=0.025)


@pytest.mark.parametrize("spec", [
    spec_at_level(0.1),
    spec_at_level(0.0),
    DispersionSpec(),
    DispersionSpec((Dispersion("CM_0", "normal", "absolute", 0.004),
                    Dispersion("beta", spread=0.07), Dispersion("Phi.omega", spread=0.3))),
    DispersionSpec(tuple(d if d.field != "rho0" else Dispersion("rho0", "normal", spread=0.1)
                         for d in spec_at_level(0.05).dispersions)
                   + (Dispersion("psi2", spread=0.3, mode="absolute"),), level=0.05),
])
def test_dump_load_round_trip(tmp_path, spec):
    p = tmp_path / "spec.toml"
    p.write_text(dump_dispersion(spec))
    assert load_dispersion(p) == spec
    # the plain-data form is what the file holds, and reads back too
    assert tomllib.loads(dump_dispersion(spec)) == spec.to_dict()
    assert dispersion_from_dict(spec.to_dict()) == spec


def test_dispersion_from_dict_names_its_source():
    with pytest.raises(ValueError, match="campaign.toml.*'levle'"):
        dispersion_from_dict({"levle": 0.1}, "campaign.toml")
    with pytest.raises(ValueError, match="campaign.toml: fields.m: .*spread"):
        dispersion_from_dict({"fields": {"m": {"spread": -1.0}}}, "campaign.toml")


def test_dump_of_an_example_file_round_trips(tmp_path):
    p, q = tmp_path / "a.toml", tmp_path / "b.toml"
    p.write_text(EXAMPLE)
    q.write_text(dump_dispersion(load_dispersion(p)))
    assert load_dispersion(q) == load_dispersion(p)


def test_dump_rejects_a_level_label_that_is_not_the_level_table():
    with pytest.raises(ValueError, match="level"):
        dump_dispersion(DispersionSpec((Dispersion("m", spread=0.1),), level=0.1))


@pytest.mark.parametrize("text, match", [
    ("levle = 0.1\n", "levle"),
    ("[fields.m]\nspread = 0.1\nsigma = 2\n", "fields.m.*sigma"),
    ("[fields.mass]\nspread = 0.1\n", "fields.mass.*unknown dispersion field 'mass'"),
    ("[fields.m]\ndistribution = 'normal'\n", "fields.m.*missing key 'spread'"),
    ("level = 0.1\n[fields.m]\nspread = -0.2\n", "fields.m.*spread must be >= 0"),
    ("level = 0.1\n[fields.m]\nspread = nan\n", "fields.m.*finite"),
    ("level = -1\n", "level"),
    ("level = 0.1\n[fields.\"Phi.k_r\"]\nmode = 'absolute'\nspread = 1.0\n", "Phi.k_r"),
    ("fields = 3\n", "fields"),
    ("level = \n", "not valid TOML"),
])
def test_bad_files_rejected_with_file_name(tmp_path, text, match):
    p = tmp_path / "bad_dispersion.toml"
    p.write_text(text)
    with pytest.raises(ValueError, match=match) as info:
        load_dispersion(p)
    assert "bad_dispersion.toml" in str(info.value)


def test_missing_file_named(tmp_path):
    with pytest.raises(FileNotFoundError, match="nowhere.toml"):
        load_dispersion(tmp_path / "nowhere.toml")


# ---------------------------------------------------------- parse_dispersion


@pytest.mark.parametrize("text, level", [("10%", 0.10), ("0.1", 0.1), (" 20% ", 0.2),
                                         ("5%", 0.05), ("0", 0.0), ("0%", 0.0)])
def test_parse_dispersion_levels(text, level):
    assert parse_dispersion(text) == spec_at_level(level)


def test_parse_dispersion_zero_means_nominal():
    s = parse_dispersion("0%").sample(sample_generator(5, 5))
    assert s.params == HFVParams()


def test_parse_dispersion_file(tmp_path):
    p = tmp_path / "d.toml"
    p.write_text(EXAMPLE)
    assert parse_dispersion(str(p)) == load_dispersion(p)
    with pytest.raises(FileNotFoundError, match="missing.toml"):
        parse_dispersion(str(tmp_path / "missing.toml"))


@pytest.mark.parametrize("text", ["abc%", "-5%", "nan", "", "60%"])
def test_parse_dispersion_rejects_bad_text(text):
    with pytest.raises(ValueError):
        parse_dispersion(text)
