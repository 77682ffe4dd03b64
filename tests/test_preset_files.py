"""Presets as files and files as data (issue 17, part 1): ``ControllerParams`` to and from TOML,
``--preset FILE.toml`` on every command that takes a preset, a file preset stored as its
contents in scenario and campaign files, and no file making hfvctl import code unless the
command line says so."""

from __future__ import annotations

import json
import math
import re
import sys

import pytest

from hfvctl.blocks.controllers import (
    PRESETS,
    StageGains,
    catc,
    get_preset,
    load_preset,
    parse_preset,
    preset_from_toml,
    preset_to_toml,
)
from hfvctl.cli.main import _parser, main
from hfvctl.sim.scenario_file import load_scenario, save_scenario, scenario_to_toml
from hfvctl.sim.scenarios import Scenario, run
from hfvctl.studies.campaign import CampaignSpec, CampaignStore
from hfvctl.studies.comparison import comparison_scenarios

# a design of our own: robust with two gains moved, so that its numbers differ from robust's
MINE = PRESETS["robust"].replace(V__k=1.6, h__ki=0.25, name="mine")


def _write(path, params):
    path.write_text(preset_to_toml(params))
    return path


def _one_error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("hfvctl: error:"), err
    return err[0]


# ------------------------------------------------------------------ the TOML form

@pytest.mark.parametrize("name", list(PRESETS))
def test_every_builtin_preset_round_trips_through_toml_to_the_same_design(name, tmp_path):
    p = PRESETS[name]
    back = preset_from_toml(preset_to_toml(p))
    assert back == p and hash(back) == hash(p)
    # the file form too, and its CATC is catc() of the same numbers
    loaded = load_preset(_write(tmp_path / f"{name}.toml", p))
    assert loaded == p
    assert get_preset(loaded, "catc") == catc(p) == get_preset(name, "catc")
    assert get_preset(loaded, "catc") != loaded  # catc changes something (ι law, c)


def test_a_preset_file_is_one_table_per_stage_holding_the_to_dict_fields():
    from hfvctl import _toml

    data = _toml.loads(preset_to_toml(MINE))
    assert data["V"]["k"] == 1.6 and data["h"]["ki"] == 0.25 and data["name"] == "mine"
    assert set(data) == set(MINE.to_dict())
    for s in ("V", "h", "gamma", "theta", "Q"):
        assert set(data[s]) == set(MINE.to_dict()[s])


_GOOD = preset_to_toml(PRESETS["robust"])


@pytest.mark.parametrize("text, match", [
    (_GOOD + "wind = 3\n", r"\[Q\]: unknown gain\(s\) \['wind'\]"),
    ("gusts = 1\n" + _GOOD, r"unknown preset field\(s\) \['gusts'\]"),
    (_GOOD.replace("k = 25.0", "k = -25.0"), r"\[Q\]: StageGains\.k must be positive"),
    (_GOOD.replace("k = 1.5", "k = nan"), r"\[V\]: StageGains\.k must be a finite number"),
    (_GOOD.replace("varsigma = 1.0", "varsigma = -1.0"), r"\[V\]: StageGains\.varsigma"),
    (_GOOD.replace("iota_num = 1.0", "iota_num = nan"), r"iota_num must be positive"),
    (_GOOD.replace("k = 1.5", "k = true"), r"\[V\]: StageGains\.k must be a finite number"),
    (_GOOD.replace("feedforward = true", 'feedforward = "yes"'), "feedforward must be true"),
    (_GOOD.replace('altitude_form = "rate"', 'altitude_form = "climb"'), "'climb'"),
    (_GOOD.split("[theta]")[0], r"missing stage table\(s\) \['\[theta\]', '\[Q\]'\]"),
    (_GOOD.replace("k = 3.0\n", ""), r"\[theta\]: k is required"),
    ("k = \n", "not valid TOML"),
])
def test_bad_preset_files_are_a_valueerror_and_one_cli_line_exit_2_nothing_written(
        text, match, tmp_path, capsys):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ValueError, match=match):
        load_preset(path)
    out = tmp_path / "out"
    assert main(["simulate", "--preset", str(path), "--t-final", "1", "--no-figures",
                 "--out", str(out)]) == 2
    line = _one_error_line(capsys)
    assert "bad.toml" in line and "--preset" in line
    assert re.search(match, line), line
    assert not out.exists()


@pytest.mark.parametrize("argv", [
    ["compare", "--t-final", "1", "--no-figures"],
    ["campaign", "--n", "1", "--t-final", "1", "--no-figures"],
    ["reproduce", "--t-final", "1", "--no-figures"],
])
def test_every_command_with_a_preset_refuses_a_bad_file_before_writing(argv, tmp_path, capsys):
    bad = tmp_path / "neg.toml"
    bad.write_text(_GOOD.replace("k = 0.5", "k = -0.5"))
    out = tmp_path / "out"
    assert main(argv + ["--preset", str(bad), "--out", str(out)]) == 2
    assert "[h]: StageGains.k must be positive" in _one_error_line(capsys)
    assert not out.exists()


def test_stability_refuses_a_bad_file_and_an_unknown_name_with_one_line(tmp_path, capsys):
    assert main(["stability", "--preset", str(tmp_path / "missing.toml")]) == 2
    assert "missing.toml" in _one_error_line(capsys)
    assert main(["stability", "--preset", "robustt"]) == 2
    line = _one_error_line(capsys)
    assert "'robustt'" in line and "tuned_floor" in line  # names the choices


def test_parse_preset_keeps_names_and_reads_files(tmp_path):
    assert parse_preset("tuned") == "tuned"  # stored by name, as before
    assert parse_preset(str(_write(tmp_path / "m.toml", MINE))) == MINE
    with pytest.raises(ValueError, match="expected one of"):
        parse_preset("nope")
    with pytest.raises(FileNotFoundError, match="nope.toml"):
        parse_preset(str(tmp_path / "nope.toml"))


def test_stage_gains_refuse_what_a_file_could_hold_wrongly():
    for bad in ({"k": math.nan}, {"k": 1.0, "r": -0.1}, {"k": 1.0, "c": math.inf},
                {"k": False}, {"k": 1.0, "ki": "1"}):
        with pytest.raises(ValueError, match="StageGains"):
            StageGains(**bad)


# ------------------------------------------------------------------ the preset command

@pytest.mark.parametrize("controller", ["aatc", "catc"])
def test_preset_command_prints_a_file_that_reads_back_to_the_preset(controller, capsys):
    assert main(["preset", "robust", "--controller", controller]) == 0
    assert preset_from_toml(capsys.readouterr().out) == get_preset("robust", controller)


# ------------------------------------------------------------------ simulate, scenario files

@pytest.mark.parametrize("controller", ["aatc", "catc"])
def test_simulate_with_a_preset_file_equals_the_named_preset_and_its_scenario_file(
        controller, tmp_path, capsys):
    """robust written out runs exactly as --preset robust; its scenario.toml reruns it."""
    path = tmp_path / "robust.toml"
    assert main(["preset", "robust"]) == 0
    path.write_text(capsys.readouterr().out)
    common = ["--controller", controller, "--t-final", "2", "--no-figures"]
    a, b, c = (tmp_path / n for n in "abc")
    assert main(["simulate", "--preset", "robust", *common, "--out", str(a)]) == 0
    assert main(["simulate", "--preset", str(path), *common, "--out", str(b)]) == 0
    csv = f"ideal_{controller}.csv"
    assert (a / csv).read_bytes() == (b / csv).read_bytes()
    # the scenario file holds the preset's contents, not the path
    text = (b / "scenario.toml").read_text()
    assert "robust.toml" not in text and str(tmp_path) not in text and "[preset.Q]" in text
    assert load_scenario(b / "scenario.toml").preset == PRESETS["robust"]
    assert main(["simulate", "--scenario", str(b / "scenario.toml"), "--no-figures",
                 "--out", str(c)]) == 0
    assert (c / csv).read_bytes() == (b / csv).read_bytes()


def test_a_changed_preset_file_runs_its_own_numbers(tmp_path):
    path = _write(tmp_path / "mine.toml", MINE)
    out, ref = tmp_path / "mine", tmp_path / "robust"
    assert main(["simulate", "--preset", str(path), "--case", "hysteresis", "--t-final", "2",
                 "--no-figures", "--out", str(out)]) == 0
    assert main(["simulate", "--preset", "robust", "--case", "hysteresis", "--t-final", "2",
                 "--no-figures", "--out", str(ref)]) == 0
    mine = json.loads((out / "metrics.json").read_text())
    robust = json.loads((ref / "metrics.json").read_text())
    lib = run(Scenario(case="hysteresis", preset=MINE, t_final=2.0))
    assert mine["e_V"]["final"] != robust["e_V"]["final"]  # the file's gains are used
    assert mine["e_V"]["final"] == pytest.approx(float(lib["e_V"][-1]), rel=0, abs=1e-12)


def test_scenario_with_a_file_preset_round_trips_and_catc_over_it_is_catc_of_it(tmp_path):
    sc = Scenario(case="deadzone", preset=MINE, t_final=1.0)
    back = load_scenario(save_scenario(sc, tmp_path / "s.toml"))
    assert back == sc and back.preset == MINE
    # like a named preset: controller = catc derives the comparator from the same numbers
    assert back.replace(controller="catc").closed_loop().controller_params == catc(MINE)
    assert back.label() == "deadzone/aatc/mine"


def test_preset_flag_over_a_scenario_file_replaces_its_design(tmp_path, capsys):
    sc = Scenario(design=PRESETS["paper"], t_final=1.0)
    path = save_scenario(sc, tmp_path / "s.toml")
    assert main(["simulate", "--scenario", str(path), "--preset", "robust", "--no-figures",
                 "--out", str(tmp_path / "o")]) == 0
    again = load_scenario(tmp_path / "o" / "scenario.toml")
    assert again.design is None and again.preset == "robust"


def test_compare_and_campaign_take_a_preset_file(tmp_path):
    path = str(_write(tmp_path / "mine.toml", MINE))
    for argv in (["compare", "--preset", path, "--out", "x"],
                 ["campaign", "--n", "1", "--preset", path, "--out", "x"],
                 ["stability", "--preset", path]):
        assert _parser().parse_args(argv).preset == MINE
    for s in comparison_scenarios(cases=("ideal",), preset=MINE):
        assert s.closed_loop().controller_params == get_preset(MINE, s.controller)


def test_stability_of_a_preset_file_equals_the_named_preset(tmp_path, capsys):
    path = _write(tmp_path / "r.toml", PRESETS["robust"])
    assert main(["stability", "--preset", "robust", "--json"]) == 0
    named = json.loads(capsys.readouterr().out)
    assert main(["stability", "--preset", str(path), "--json"]) == 0
    assert json.loads(capsys.readouterr().out) == named


# ------------------------------------------------------------------ campaign files

def test_campaign_spec_stores_a_file_preset_as_its_contents_and_a_name_as_a_name():
    spec = CampaignSpec(n=2, preset=MINE)
    text = spec.to_toml()
    assert "[preset.V]" in text and "k = 1.6" in text
    back = CampaignSpec.from_toml(text)
    assert back == spec and hash(back) == hash(spec)
    assert back.scenario(0, "hysteresis", "catc").closed_loop().controller_params == catc(MINE)
    named = CampaignSpec(n=2, preset="tuned_floor")
    assert 'preset = "tuned_floor"' in named.to_toml()
    # an old campaign.toml (a name) still loads
    assert CampaignSpec.from_toml(named.to_toml()) == named


def test_a_resumed_campaign_matches_the_same_contents_and_refuses_others(tmp_path):
    d = tmp_path / "c"
    first = CampaignStore(d)
    first.open(CampaignSpec(n=2, preset=MINE, t_final=1.0))
    first.close()
    # the same numbers read from another file: the same campaign
    again = CampaignStore(d)
    again.open(CampaignSpec(n=2, preset=preset_from_toml(preset_to_toml(MINE)), t_final=1.0))
    again.close()
    other = CampaignStore(d)
    with pytest.raises(ValueError, match="different campaign"):
        other.open(CampaignSpec(n=2, preset=MINE.replace(V__k=1.61), t_final=1.0))


# ------------------------------------------------------------------ files are data

def _marker_module(tmp_path, monkeypatch, name: str):
    """A module that leaves a file behind when imported (and whose f is not a block)."""
    marker = tmp_path / f"{name}.imported"
    (tmp_path / f"{name}.py").write_text(
        f"from pathlib import Path\nPath({str(marker)!r}).write_text('x')\n"
        "def f(*args):\n    return 42\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(sys.modules, name, raising=False)
    return marker


@pytest.mark.parametrize("where, flag", [("controller", "--controller"),
                                         ("Phi", "--actuator-phi"),
                                         ("delta_e", "--actuator-de")])
def test_a_scenario_file_naming_code_is_refused_unless_the_command_line_allows_it(
        where, flag, tmp_path, monkeypatch, capsys):
    name = f"hfv17_{where}"
    marker = _marker_module(tmp_path, monkeypatch, name)
    ref = f"{name}:f"
    sc = (Scenario(controller=ref, t_final=1.0) if where == "controller" else
          Scenario(t_final=1.0, actuator_blocks={where: ref}))
    path = save_scenario(sc, tmp_path / "sent.toml")
    assert load_scenario(path) == sc and not marker.exists()  # reading imports nothing
    out = tmp_path / "o"
    assert main(["simulate", "--scenario", str(path), "--no-figures", "--out", str(out)]) == 2
    line = _one_error_line(capsys)
    assert "sent.toml" in line and repr(ref) in line and f"{flag} {ref}" in line
    assert "--allow-code" in line
    assert not marker.exists() and not out.exists()
    # another block typed on the command line does not vouch for this one
    other = "--actuator-de" if flag != "--actuator-de" else "--actuator-phi"
    assert main(["simulate", "--scenario", str(path), other, "x:y", "--no-figures",
                 "--out", str(out)]) == 2
    assert not marker.exists()
    capsys.readouterr()
    # the same name given as the flag, or --allow-code: imported (f is not a block: exit 2)
    for allow in ([flag, ref], ["--allow-code"]):
        monkeypatch.delitem(sys.modules, name, raising=False)
        marker.unlink(missing_ok=True)
        assert main(["simulate", "--scenario", str(path), *allow, "--no-figures",
                     "--out", str(out)]) == 2
        assert "not a python-control system" in _one_error_line(capsys)
        assert marker.exists()


def test_a_flag_that_replaces_the_files_code_needs_no_permission(tmp_path, monkeypatch):
    marker = _marker_module(tmp_path, monkeypatch, "hfv17_replaced")
    path = save_scenario(Scenario(controller="hfv17_replaced:f", t_final=1.0),
                         tmp_path / "sent.toml")
    assert main(["simulate", "--scenario", str(path), "--controller", "aatc", "--no-figures",
                 "--out", str(tmp_path / "o")]) == 0
    assert not marker.exists()


def test_a_campaign_toml_naming_code_is_never_imported_on_resume(tmp_path, monkeypatch,
                                                                 capsys):
    marker = _marker_module(tmp_path, monkeypatch, "hfv17_campaign")
    out = tmp_path / "c"
    out.mkdir()
    planted = CampaignSpec(n=1, t_final=1.0, controllers=("aatc", "hfv17_campaign:f"),
                           actuator_blocks={"Phi": "hfv17_campaign:f"})
    (out / "campaign.toml").write_text(planted.to_toml())
    assert main(["campaign", "--n", "1", "--t-final", "1", "--workers", "1", "--no-figures",
                 "--out", str(out)]) == 2
    assert "different campaign" in _one_error_line(capsys)
    assert not marker.exists()


def test_scenario_text_never_holds_a_path_for_a_file_preset(tmp_path):
    path = _write(tmp_path / "p.toml", MINE)
    text = scenario_to_toml(Scenario(preset=load_preset(path)))
    assert str(path) not in text and "p.toml" not in text
