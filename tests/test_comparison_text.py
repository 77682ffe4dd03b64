"""compare's summary sentences say what their numbers say (issue 25: no "1× below", no
"close to" for a 4.8× difference). References: the ratios by hand."""

import pytest

from hfvctl.studies.comparison import conclusions


def _metrics(eVa, eVc, eha, ehc, shrinking=True):
    rms = {"0-50": 1.0, "50-100": 0.5, "100-150": 0.2, "150-200": 0.01 if shrinking else 0.4}

    def m(eV, eh):
        return {"status": "ok", "e_V": {"rms": rms, "final": eV}, "e_h": {"final": eh}}

    return {"hysteresis": {"aatc": m(eVa, eha), "catc": m(eVc, ehc)}}


@pytest.mark.parametrize("eha, ehc, words", [
    (2.66, 12.7, "4.8× below CATC's 12.7 ft"),        # 12.7 / 2.66 = 4.77
    (0.05, 12.7, "254× below CATC's 12.7 ft"),        # 254.0
    (12.0, 11.0, "within 25 % of CATC's 11 ft"),      # 1.09
    (30.0, 12.0, "2.5× above CATC's 12 ft"),          # 2.5
])
def test_the_altitude_sentence_carries_the_ratio(eha, ehc, words):
    (line,) = conclusions(_metrics(1.0e-4, 0.0176, eha, ehc))
    assert words in line and "close to" not in line


def test_the_velocity_sentence_carries_the_ratio_and_never_says_1x_below():
    (line,) = conclusions(_metrics(1.0e-4, 0.0176, 1.0, 10.0))
    assert "176× below CATC's 0.018 ft/s" in line and "keeps shrinking" in line
    (line,) = conclusions(_metrics(0.0176, 0.018, 1.0, 10.0, shrinking=False))
    assert "within 25 % of CATC's 0.018 ft/s" in line and "1× below" not in line
    assert "does not keep shrinking" in line
