"""The command-line interface, called in-process (hfvctl.cli.main.main) and once as the
installed console script. Expected numbers are SPEC's (section 2 trim and modes,
section 4 filter) or derived here from tests/oracle.py."""

import csv
import json
import math
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg

sys.path.insert(0, str(Path(__file__).resolve().parent))
import oracle  # noqa: E402

from hfvctl.cli.main import main  # noqa: E402

NUM = r"[-+]?\d+(?:\.\d+)?(?:e[-+]?\d+)?"


def _run(argv):
    """Exit status of main(argv), whether returned or raised as SystemExit."""
    try:
        return main(argv)
    except SystemExit as exc:
        return exc.code


# -------------------------------------------------------------------- trim

def test_trim_prints_spec_values(capsys):
    assert main(["trim", "--V", "7700", "--h", "85000"]) == 0
    out = capsys.readouterr().out
    # SPEC 2: alpha = theta ~ 1.6459 deg, Phi ~ 0.2681, delta_e ~ 12.543 deg
    assert re.search(r"alpha\s*=\s*1\.6459 deg", out)
    assert re.search(r"theta\s*=\s*1\.6459 deg", out)
    assert re.search(r"Phi\s*=\s*0\.2681\b", out)
    assert re.search(r"delta_e\s*=\s*12\.543 deg", out)
    # Table 1 static deflections, reproduced by the calibration (SPEC 2)
    assert re.search(r"eta1\s*=\s*0\.9700\b", out) and re.search(r"eta2\s*=\s*0\.7967\b", out)


def test_trim_json(capsys):
    assert main(["trim", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    # SPEC's 5 digits: half a unit of the last one
    assert d["alpha_deg"] == pytest.approx(1.6459, abs=5e-5)
    assert d["Phi"] == pytest.approx(0.2681, abs=5e-5)
    assert d["delta_e_deg"] == pytest.approx(12.543, abs=5e-4)
    assert d["alpha"] == pytest.approx(math.radians(d["alpha_deg"]), rel=1e-12)  # units
    assert (d["V"], d["h"], d["gamma"]) == (7700.0, 85000.0, 0.0)


@pytest.mark.parametrize("argv, word", [
    (["trim", "--V", "-5"], "--V"),
    (["trim", "--h", "nan"], "--h"),
    (["trim", "--V", "2000"], "no trim"),
    (["simulate", "--case", "gusty", "--out", "unused"], "gusty"),
])
def test_bad_input_exit_2_one_line(argv, word, capsys):
    assert _run(argv) == 2
    cap = capsys.readouterr()
    lines = cap.err.strip().splitlines()
    assert len(lines) == 1, cap.err
    assert word in lines[0]
    assert "Traceback" not in cap.err and "Traceback" not in cap.out


def test_main_returns_status_for_argument_errors(capsys):
    """hfvctl.cli.main.main's docstring: "returns the exit status". An argument error
    must come back as the return value 2, like the other bad-input path
    (``trim --V 2000`` returns 2), not as a SystemExit raised out of main()."""
    raised = []
    for argv in (["trim", "--V", "-5"], ["trim", "--h", "nan"],
                 ["simulate", "--case", "gusty", "--out", "unused"]):
        try:
            rc = main(argv)
        except SystemExit as exc:
            raised.append(f"main({argv}) raised SystemExit({exc.code})")
            continue
        assert rc == 2
    capsys.readouterr()
    assert not raised, "; ".join(raised) + " instead of returning 2"


# --------------------------------------------------------------- linearize

def _oracle_de_to_h_zeros():
    """Transmission zeros delta_e -> h of the oracle's rigid linearisation at the
    trim (psi = 0, so the flexible states do not feed back into the rigid ones)."""
    P = oracle.default_params()
    names = ("V", "h", "gamma", "theta", "Q", "eta1", "eta1_dot", "eta2", "eta2_dot")
    x0 = np.array([7700.0, 85000.0, 0.0, oracle.TRIM_ALPHA, 0.0, 0.97, 0.0, 0.7967, 0.0])
    u0 = np.array([oracle.TRIM_PHI, oracle.TRIM_DE])

    def f(x, u):
        d = oracle.plant_rhs(dict(zip(names, x)), {"Phi": u[0], "delta_e": u[1]}, P)
        return np.array([d[n] for n in names[:5]])

    A = np.zeros((5, 5))
    for j in range(5):
        h = 1e-6 * max(1.0, abs(x0[j]))
        e = np.zeros(9)
        e[j] = h
        A[:, j] = (f(x0 + e, u0) - f(x0 - e, u0)) / (2 * h)
    b = (f(x0, u0 + [0, 1e-6]) - f(x0, u0 - [0, 1e-6])) / 2e-6
    M = np.zeros((6, 6))
    M[:5, :5], M[:5, 5], M[5, 1] = A, b, 1.0
    z = scipy.linalg.eigvals(M, np.diag([1.0] * 5 + [0.0]))
    return np.sort(z[np.isfinite(z)].real)


def test_linearize_lists_modes_and_nonminimum_phase_zero(capsys):
    assert main(["linearize"]) == 0
    out = capsys.readouterr().out
    for label in ("short period", "phugoid", "flexible 1", "flexible 2", "altitude"):
        assert label in out
    sp = [float(v) for v in re.findall(rf"short period\s+({NUM})", out)]
    # SPEC 2: short period near -1.76 and +1.69 (unstable): one unit of last digit
    assert sorted(sp) == [pytest.approx(-1.76, abs=0.01), pytest.approx(1.69, abs=0.01)]
    ph = re.findall(rf"phugoid\s+({NUM}) ({NUM})j", out)
    assert len(ph) == 2
    for re_, im in ph:  # SPEC 2: -0.0008 +- 0.0423j
        assert float(re_) == pytest.approx(-0.0008, abs=1e-4)
        assert abs(float(im)) == pytest.approx(0.0423, abs=1e-4)
    zline = next(line for line in out.splitlines() if "delta_e -> h" in line)
    zeros = [float(v) for v in re.findall(NUM, zline.split(":", 1)[1])]
    positive = [z for z in zeros if z > 0]
    assert len(positive) == 1
    assert positive[0] == pytest.approx(3.50, abs=0.05)   # SPEC 2: "near +3.5"
    # independent: the oracle's zero (printed to 4 decimals; hfvctl's forward
    # difference linearisation adds ~1e-4)
    assert positive[0] == pytest.approx(_oracle_de_to_h_zeros()[-1], abs=1e-3)


# ------------------------------------------------------------------ filters

def test_filters(capsys):
    assert main(["filters"]) == 0
    out = capsys.readouterr().out
    assert re.search(r"damping\s*:\s*0\.9500\b", out)             # SPEC 4 zeta
    assert re.search(r"natural frequency\s*:\s*0\.0300 rad/s", out)  # SPEC 4 wn
    assert re.search(r"DC gain\s*:\s*1\.000000\b", out)
    # poles -zeta wn +- j wn sqrt(1 - zeta^2) = -0.0285 +- 0.0094j (by hand)
    wd = 0.03 * math.sqrt(1 - 0.95**2)
    pline = next(line for line in out.splitlines() if "poles" in line)
    pairs = re.findall(rf"({NUM}) ({NUM})j", pline)
    assert len(pairs) == 2
    for re_, im in pairs:
        assert float(re_) == pytest.approx(-0.0285, abs=5e-5)
        assert abs(float(im)) == pytest.approx(wd, abs=5e-5)


# ---------------------------------------------------------------- stability

def test_stability_paper_unstable(capsys):
    assert main(["stability", "--preset", "paper"]) == 0
    out = capsys.readouterr().out
    assert "UNSTABLE" in out
    reals = [float(v) for v in re.findall(rf"^\s+({NUM})\s+\(dominant", out, re.M)]
    positive = sorted(v for v in reals if v > 0)
    # SPEC 5.1 "near +35.7 and +3.4" (one and a half units of the last digit)
    assert positive == [pytest.approx(3.4, abs=0.15), pytest.approx(35.7, abs=0.15)]


def test_stability_tuned_stable(capsys):
    assert main(["stability", "--preset", "tuned", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["stable"] is True
    assert all(row["real"] < 0 for row in d["eigenvalues"])
    reals = sorted(r["real"] for r in d["eigenvalues"] if r["imag"] == 0.0)
    assert reals[0] == pytest.approx(-30.9, abs=0.1)   # SPEC 5.3 V pole


def test_stability_reports_integral_loop_and_margins_of_the_library(capsys):
    from hfvctl.loop.stability import integral_stability, loop_margins

    assert main(["stability", "--preset", "robust", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    full = integral_stability("robust", servo_tau=0.03)
    assert d["with_integrals_and_servo"]["stable"] is full.stable is True
    got = np.sort_complex([complex(r["real"], r["imag"])
                           for r in d["with_integrals_and_servo"]["eigenvalues"]])
    assert np.allclose(got, np.sort_complex(full.eigenvalues), rtol=0, atol=1e-12)
    for loop in ("delta_e", "Phi", "h"):
        m = loop_margins("robust", loop, servo_tau=0.03)
        assert d["margins"][loop]["disk_margin"] == pytest.approx(m.disk_margin, rel=1e-12)
        # a stable loop's disk margin is positive; a symmetric disk of alpha guarantees
        # gains (1 - a/2)/(1 + a/2) .. its inverse (by definition)
        a = m.disk_margin
        assert a > 0 and d["margins"][loop]["disk_gain_margin"][0] == pytest.approx(
            (1 - a / 2) / (1 + a / 2), rel=1e-12)


# ----------------------------------------------------------------- simulate

@pytest.fixture(scope="module")
def warm_engine():
    """Trace the loop in this process first, so the timed CLI runs below do not spend
    their first wall-clock second on it (which makes run() print a progress line; see
    the next-but-one test)."""
    from hfvctl.sim.scenarios import Scenario, run

    run(Scenario(case="ideal", preset="paper", t_final=0.05))


def test_simulate_paper_diverges(tmp_path, capsys, warm_engine):
    out = tmp_path / "paper"
    rc = main(["simulate", "--preset", "paper", "--case", "ideal", "--t-final", "20",
               "--out", str(out), "--no-figures"])
    assert rc == 3
    cap = capsys.readouterr()
    err = cap.err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("diverged at t = "), cap.err
    t_div = float(re.match(rf"diverged at t = ({NUM}) s", err[0]).group(1))
    assert 0.0 < t_div < 10.0                                    # SPEC 5.1
    with open(out / "ideal_aatc.csv", newline="") as fh:
        rows = list(csv.reader(fh))
    header = rows[0]
    assert header[0] == "t [s]"
    for col in ("V [ft/s]", "h [ft]", "gamma [rad]", "e_V [ft/s]", "e_h [ft]",
                "delta_e_cmd [rad]", "Phi [-]"):
        assert col in header
    data = np.array(rows[1:], dtype=float)
    assert data.shape[1] == len(header) and data.shape[0] >= 1
    assert np.all(np.isfinite(data))                              # no NaN rows
    assert data[-1, 0] < 10.0 and data[-1, 0] <= t_div            # stops before the event
    assert not list(out.glob("*.png"))                            # --no-figures
    m = json.loads((out / "metrics.json").read_text())
    assert m["status"] == "diverged"
    assert m["diverged_at"] == pytest.approx(t_div, abs=5e-4)     # printed to 3 decimals


def test_simulate_diverged_stderr_one_line_even_for_slow_runs(tmp_path, capsys, monkeypatch):
    """cli.py's contract for exit 3: *one line* "diverged at t = ..." on stderr.
    run() reports progress about once per wall-clock second through the CLI's
    progress printer, which writes to stderr too; a run that takes more than a
    second before it diverges (long horizons, or a cold numba cache: measured
    ~6 s of compilation) then puts extra lines on stderr. Simulated here with a
    clock that advances 0.75 s per reading, only inside hfvctl.sim.scenarios."""
    import hfvctl.sim.scenarios as scenarios

    class SlowClock:
        now = 0.0

        def perf_counter(self):
            self.now += 0.75
            return self.now

    monkeypatch.setattr(scenarios, "time", SlowClock())
    rc = main(["simulate", "--preset", "paper", "--case", "ideal", "--t-final", "20",
               "--out", str(tmp_path / "slow"), "--no-figures"])
    assert rc == 3
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("diverged at t = "), err


def test_simulate_short_ok(tmp_path, capsys):
    out = tmp_path / "ok"
    assert main(["simulate", "--case", "ideal", "--t-final", "5", "--out", str(out)]) == 0
    capsys.readouterr()
    m = json.loads((out / "metrics.json").read_text())
    assert m["status"] == "ok" and m["t_end"] == 5.0
    assert (out / "ideal_aatc.csv").exists()
    with open(out / "ideal_aatc.csv", newline="") as fh:
        rows = list(csv.reader(fh))
    t = np.array([float(r[0]) for r in rows[1:]])
    # default 20 Hz output grid over [0, 5] s
    np.testing.assert_allclose(t, np.arange(101) * 0.05, atol=1e-9)
    # e_V column is V - V_ref (SPEC 1), up to the CSV's 10 significant digits
    h = rows[0]
    cols = {name: np.array([float(r[h.index(name)]) for r in rows[1:]])
            for name in ("V [ft/s]", "V_ref [ft/s]", "e_V [ft/s]")}
    assert np.max(np.abs(cols["e_V [ft/s]"] - (cols["V [ft/s]"] - cols["V_ref [ft/s]"]))) \
        < 1e-5   # 10 digits of ~8000 ft/s: 1e-6 per column


# --------------------------------------------------------- console script

def test_console_script_help():
    exe = shutil.which("hfvctl", path=str(Path(sys.executable).parent))
    assert exe is not None, "console script hfvctl not installed next to the interpreter"
    proc = subprocess.run([exe, "--help"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0
    assert proc.stdout.startswith("usage: hfvctl")
    for cmd in ("trim", "linearize", "filters", "stability", "simulate", "compare",
                "reproduce"):
        assert cmd in proc.stdout
