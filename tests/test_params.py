"""Tests of hfvctl.model.params: defaults vs SPEC section 2, calibration, provenance,
validation and file round trips."""

import dataclasses
import json
import math
import re

import oracle
import pytest

from hfvctl.model.params import PROVENANCE, HFVParams, load_params, save_params

# SPEC section 2 default parameter table, typed from SPEC.md (not from the code).
SPEC_TABLE = {
    "m": 300.0, "Iyy": 5.0e5, "g": 32.174, "S": 17.0, "cbar": 17.0, "z_T": 8.36,
    "rho0": 6.7429e-5, "h0": 85000.0, "hs": 21358.8,
    "CL_a": 4.6773, "CL_de": 0.76224, "CL_0": -0.018714,
    "CD_a2": 5.8224, "CD_a": -0.045315, "CD_de2": 0.81993, "CD_de": 2.7699e-4,
    "CD_0": 0.010131,
    "CM_a2": 6.2926, "CM_a": 2.1335, "CM_0": 0.18979, "c_e": -1.2897,
    "beta": (-3.7693e5, -3.7225e4, 2.6814e4, -1.7277e4, 3.5542e4, -2.4216e3, 6.3785e3,
             -100.90),
    "zeta1": 0.02, "zeta2": 0.02, "omega1": 21.6, "omega2": 50.5,
    "psi1": 0.0, "psi2": 0.0,
    # SPEC: "Default N1 = N1^a a and N2 = N2^a a (all other N coefficients zero)"
    "N1_a2": 0.0, "N1_0": 0.0, "N2_a2": 0.0, "N2_de": 0.0, "N2_0": 0.0,
}
# Table 1 static deflections the calibration must reproduce (SPEC 2).
ETA1_STAR, ETA2_STAR = 0.97, 0.7967

NUMERIC_SCALARS = [n for n in HFVParams.numeric_names() if n != "beta"]


def _named(name):
    """Regex matching ``name`` as a whole word (so 'm' does not match 'must')."""
    return rf"(?<![A-Za-z0-9_]){re.escape(name)}(?![A-Za-z0-9_])"


@pytest.mark.parametrize("name", sorted(SPEC_TABLE))
def test_default_equals_spec_table(name):
    # Exact: the code and this table both hold the same decimal literals.
    assert getattr(HFVParams(), name) == SPEC_TABLE[name]


def test_every_numeric_field_is_in_spec_table_or_calibrated():
    # The only fields not in the SPEC table are the two calibrated N coefficients.
    assert set(HFVParams.numeric_names()) - set(SPEC_TABLE) == {"N1_a", "N2_a"}


def test_calibrated_forcing_equals_omega2_eta_over_independent_trim_alpha(oracle_trim):
    # alpha* from an independent trim: fsolve on the oracle's equations, with
    # the N coefficients zeroed (psi = 0, so the rigid trim does not depend on them).
    P = oracle.default_params()
    P.update(N1_a=0.0, N2_a=0.0)
    x, _ = oracle_trim(7700.0, 85000.0, P)
    alpha_star = x[3] - x[2]
    p = HFVParams()
    # 1e-9 relative: fsolve converges alpha* to ~1e-14; the defaults are
    # stored to 17 digits, so only the trim's conditioning enters.
    assert p.N1_a == pytest.approx(SPEC_TABLE["omega1"] ** 2 * ETA1_STAR / alpha_star, rel=1e-9)
    assert p.N2_a == pytest.approx(SPEC_TABLE["omega2"] ** 2 * ETA2_STAR / alpha_star, rel=1e-9)
    # and alpha* itself is SPEC's 1.6459 deg (4 decimals given -> 5e-5 deg).
    assert math.degrees(alpha_star) == pytest.approx(1.6459, abs=5e-5)


@pytest.mark.parametrize("name", [f.name for f in dataclasses.fields(HFVParams)])
def test_every_field_has_a_provenance_kind(name):
    kind, source = PROVENANCE[name]
    assert kind in {"literature", "calibrated", "assumed"}
    assert isinstance(source, str) and source.strip()
    assert HFVParams().provenance(name) == (kind, source)


def test_provenance_kinds_follow_spec():
    # SPEC 2: the table rows are literature (CFM / Parker / standard gravity),
    # the N^alpha coefficients are calibrated, psi are not given anywhere.
    for name in SPEC_TABLE:
        if name.startswith(("psi", "N1", "N2")):
            continue
        assert PROVENANCE[name][0] == "literature", name
    assert PROVENANCE["N1_a"][0] == "calibrated"
    assert PROVENANCE["N2_a"][0] == "calibrated"
    for name in ("psi1", "psi2", "N1_a2", "N1_0", "N2_a2", "N2_de", "N2_0"):
        assert PROVENANCE[name][0] != "literature", name


def test_provenance_of_unknown_field_raises():
    with pytest.raises(ValueError, match="not_a_field"):
        HFVParams().provenance("not_a_field")


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize("name", NUMERIC_SCALARS)
def test_non_finite_field_rejected_with_its_name(name, bad):
    with pytest.raises(ValueError, match=_named(name)):
        HFVParams(**{name: bad})


@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_non_finite_beta_entry_rejected(bad):
    beta = list(SPEC_TABLE["beta"])
    beta[3] = bad
    with pytest.raises(ValueError, match=_named("beta")):
        HFVParams(beta=tuple(beta))


@pytest.mark.parametrize("value", [0.0, -1.0])
@pytest.mark.parametrize("name", ["m", "Iyy", "S", "cbar", "rho0", "hs", "omega1", "omega2"])
def test_non_positive_field_rejected(name, value):
    with pytest.raises(ValueError, match=_named(name)):
        HFVParams(**{name: value})


@pytest.mark.parametrize("name", ["zeta1", "zeta2"])
def test_negative_damping_rejected(name):
    with pytest.raises(ValueError, match=_named(name)):
        HFVParams(**{name: -0.01})


@pytest.mark.parametrize("length", [0, 7, 9])
def test_beta_of_wrong_length_rejected(length):
    with pytest.raises(ValueError, match=_named("beta")):
        HFVParams(beta=tuple(float(i) for i in range(length)))


def test_non_numeric_field_rejected():
    with pytest.raises(ValueError, match=_named("m")):
        HFVParams(m="heavy")


def test_replace_validates_and_rejects_unknown_fields():
    p = HFVParams()
    assert p.replace(m=310.0).m == 310.0
    assert p.replace(m=310.0).Iyy == SPEC_TABLE["Iyy"]
    with pytest.raises(ValueError, match=_named("m")):
        p.replace(m=-310.0)
    with pytest.raises(ValueError, match="wingspan"):
        p.replace(wingspan=3.0)


def test_params_are_frozen():
    with pytest.raises(dataclasses.FrozenInstanceError):
        HFVParams().m = 1.0


def _non_default():
    return HFVParams(
        m=310.25, psi1=12.5, psi2=-3.75, N1_a2=1.5, N2_de=-2.25, N2_0=0.1 + 0.2,
        beta=tuple(b * 1.1 for b in SPEC_TABLE["beta"]), source="test set \"quoted\"")


@pytest.mark.parametrize("suffix", [".toml", ".json", ".TOML"])
def test_file_round_trip(tmp_path, suffix):
    p = _non_default()
    path = save_params(p, tmp_path / f"params{suffix}")
    q = load_params(path)
    # Exact: repr/JSON of a float round-trips bit for bit.
    assert q == p
    assert q.to_dict() == p.to_dict()
    assert q.source == p.source


def test_hand_written_toml_with_hfv_table(tmp_path):
    path = tmp_path / "p.toml"
    path.write_text("[hfv]\nm = 320\nbeta = [1, 2, 3, 4, 5, 6, 7, 8]\n")
    q = load_params(path)
    assert q.m == 320.0
    assert q.beta == (1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0)
    assert q.Iyy == SPEC_TABLE["Iyy"]  # missing fields keep the defaults


@pytest.mark.parametrize("suffix", [".toml", ".json"])
def test_unknown_field_in_file_rejected(tmp_path, suffix):
    path = tmp_path / f"p{suffix}"
    if suffix == ".toml":
        path.write_text("m = 300.0\nwing_sweep = 1.0\n")
    else:
        path.write_text(json.dumps({"m": 300.0, "wing_sweep": 1.0}))
    with pytest.raises(ValueError, match="wing_sweep"):
        load_params(path)


def test_invalid_value_in_file_rejected(tmp_path):
    path = tmp_path / "p.json"
    path.write_text(json.dumps({"Iyy": -5.0}))
    with pytest.raises(ValueError, match=_named("Iyy")):
        load_params(path)


@pytest.mark.parametrize("func", ["load", "save"])
def test_unsupported_file_suffix_rejected(tmp_path, func):
    path = tmp_path / "p.yaml"
    path.write_text("m: 300\n")
    with pytest.raises(ValueError, match="p.yaml"):
        if func == "load":
            load_params(path)
        else:
            save_params(HFVParams(), path)
