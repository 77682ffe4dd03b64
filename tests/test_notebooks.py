"""The tutorial notebooks: stored without outputs, run top to bottom, agree with the CLI.

* every notebook in ``notebooks/`` is committed with cleared outputs;
* each one executes with nbclient (kernel ``python3``, matplotlib's inline backend,
  working directory a temporary one) without any cell raising (slow);
* the key numbers notebooks 02 and 03 compute (their ``KEY_NUMBERS`` dict)
  equal what ``hfvctl trim/linearize/stability --json`` and
  ``hfvctl compare --no-figures`` give for the same settings (slow). Same
  code and settings, deterministic: compared to 1e-9 relative.

Each notebook is executed once per session; the execution and the CLI
comparison share the result. After the notebook's own cells, one cell is
appended in memory that prints ``KEY_NUMBERS`` (and the kernel's
``sys.prefix``) as JSON.
"""

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import nbformat
import pytest

NOTEBOOK_DIR = Path(__file__).resolve().parents[1] / "notebooks"
NOTEBOOKS = sorted(NOTEBOOK_DIR.glob("*.ipynb"))
EXPECTED = ("01_blocks_and_interconnect.ipynb", "02_trim_and_linearize_at_cruise.ipynb",
            "03_aatc_vs_catc.ipynb", "04_robustness.ipynb", "05_your_own_controller.ipynb",
            "06_worst_case_search.ipynb")
KERNEL = "python3"
CELL_TIMEOUT = 600  # s per cell
REL = 1e-9
_MARK = "HFVCTL_NOTEBOOK_REPORT="
_REPORT_CELL = (
    "import json as _json, sys as _sys\n"
    f"print({_MARK!r} + _json.dumps({{'prefix': _sys.prefix, "
    "'key_numbers': globals().get('KEY_NUMBERS')}))"
)


def _ids(paths):
    return [p.stem for p in paths]


# ----------------------------------------------------------- (a) cleared outputs

def test_expected_notebooks_present():
    names = {p.name for p in NOTEBOOKS}
    missing = [n for n in EXPECTED if n not in names]
    assert not missing, f"missing notebooks in {NOTEBOOK_DIR}: {missing}"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=_ids(NOTEBOOKS))
def test_notebook_outputs_cleared(path):
    nb = nbformat.read(path, as_version=4)
    nbformat.validate(nb)
    dirty = [k for k, cell in enumerate(nb.cells) if cell.cell_type == "code"
             and (cell.get("execution_count") is not None or cell.get("outputs"))]
    assert not dirty, (f"{path.name}: code cells {dirty} have outputs or an execution count; "
                       "clear them before committing")


# ----------------------------------------------------------- execution (shared)

@pytest.fixture(scope="session")
def kernel_name():
    """The ``python3`` kernel, checked to exist.

    ipykernel (test extra) is installed in the same environment as pytest;
    jupyter_client then provides ``python3`` (the environment's kernelspec
    or ipykernel's built-in one) and starts it with ``sys.executable``.
    Only if no ``python3`` kernelspec can be found at all is one registered
    for this interpreter, with ``python -m ipykernel install --user --name
    python3`` (a user-level kernelspec; nothing is installed otherwise).
    """
    import ipykernel  # noqa: F401  (fail clearly if the test extra is missing)
    from jupyter_client.kernelspec import KernelSpecManager, NoSuchKernel

    try:
        KernelSpecManager().get_kernel_spec(KERNEL)
    except NoSuchKernel:
        subprocess.run([sys.executable, "-m", "ipykernel", "install", "--user",
                        "--name", KERNEL], check=True)
        KernelSpecManager().get_kernel_spec(KERNEL)
    return KERNEL


@pytest.fixture(scope="session")
def executed(kernel_name, tmp_path_factory):
    """``executed(name)``: run notebook ``name`` once; returns its report dict."""
    from nbclient import NotebookClient

    cache: dict[str, object] = {}

    def execute(name: str) -> dict:
        if name not in cache:
            nb = nbformat.read(NOTEBOOK_DIR / name, as_version=4)
            nb.cells.append(nbformat.v4.new_code_cell(_REPORT_CELL))
            workdir = tmp_path_factory.mktemp(Path(name).stem)
            client = NotebookClient(nb, kernel_name=kernel_name, timeout=CELL_TIMEOUT,
                                    resources={"metadata": {"path": str(workdir)}})
            with pytest.MonkeyPatch.context() as mp:
                # the kernel inherits this environment: figures inline, as the docs show them
                mp.setenv("MPLBACKEND", "module://matplotlib_inline.backend_inline")
                try:
                    client.execute()
                except Exception as exc:  # CellExecutionError, timeouts, dead kernel
                    cache[name] = exc
                else:
                    cache[name] = _report(nb)
                    _keep_executed(nb, name)
        result = cache[name]
        if isinstance(result, Exception):
            raise result
        assert os.path.realpath(result["prefix"]) == os.path.realpath(sys.prefix), (
            f"the {kernel_name!r} kernel runs in {result['prefix']}, not in this "
            f"environment ({sys.prefix}); fix the kernelspec")
        return result

    return execute


def _keep_executed(nb, name: str) -> None:
    """Leave the executed notebook (without the report cell) where the documentation build
    reads it, when ``HFVCTL_EXECUTED_NOTEBOOKS`` names a directory (``.ci/run``): each
    notebook then runs once per CI run. Written whole (temporary file, then rename)."""
    target = os.environ.get("HFVCTL_EXECUTED_NOTEBOOKS")
    if not target:
        return
    out = nbformat.from_dict(nb)
    out.cells = out.cells[:-1]
    Path(target).mkdir(parents=True, exist_ok=True)
    tmp = Path(target) / f".{name}.tmp"
    nbformat.write(out, tmp)
    os.replace(tmp, Path(target) / name)


def _report(nb) -> dict:
    text = "".join(o.get("text", "") for o in nb.cells[-1].outputs
                   if o.get("output_type") == "stream" and o.get("name") == "stdout")
    line = next(ln for ln in text.splitlines() if ln.startswith(_MARK))
    return json.loads(line[len(_MARK):])


# ----------------------------------------------------------- (b) each notebook runs

@pytest.mark.slow
@pytest.mark.parametrize("path", NOTEBOOKS, ids=_ids(NOTEBOOKS))
def test_notebook_runs(path, executed):
    executed(path.name)  # raises (with the failing cell) if any cell raises


# ----------------------------------------------------------- (c) key numbers = CLI

def _cli_json(capsys, argv):
    from hfvctl.cli.main import main

    capsys.readouterr()
    rc = main(argv)
    out = capsys.readouterr().out
    assert rc == 0, f"hfvctl {' '.join(argv)} exited with {rc}"
    return json.loads(out)


def _same(value, expected):
    return value == pytest.approx(expected, rel=REL, abs=0.0)


@pytest.mark.slow
def test_notebook02_key_numbers_match_cli(executed, capsys):
    key = executed("02_trim_and_linearize_at_cruise.ipynb")["key_numbers"]
    assert key is not None, "notebook 02 defines no KEY_NUMBERS"

    trim = _cli_json(capsys, ["trim", "--json"])
    for name in ("alpha_deg", "Phi", "delta_e_deg"):
        assert _same(key["trim"][name], trim[name]), (name, key["trim"][name], trim[name])

    end = key["trim_end"]
    assert (end["V"], end["h"]) == (8000.0, 86000.0)
    trim_end = _cli_json(capsys, ["trim", "--V", "8000", "--h", "86000", "--json"])
    for name in ("alpha_deg", "Phi", "delta_e_deg"):
        assert _same(end[name], trim_end[name]), (name, end[name], trim_end[name])

    lin = _cli_json(capsys, ["linearize", "--json"])
    short_period = max(m["real"] for m in lin["modes"] if m["label"] == "short period")
    assert short_period > 0
    assert _same(key["short_period_unstable"], short_period)
    nmp = max(z[0] for z in lin["zeros_delta_e_to_h"] if z[0] > 0)
    assert _same(key["nmp_zero_delta_e_h"], nmp)

    for preset in ("paper", "tuned"):
        stab = _cli_json(capsys, ["stability", "--preset", preset, "--json"])
        assert key[f"{preset}_preset_stable"] is stab["stable"], preset


@pytest.mark.slow
def test_notebook03_key_numbers_match_cli(executed, capsys, tmp_path):
    key = executed("03_aatc_vs_catc.ipynb")["key_numbers"]
    assert key is not None, "notebook 03 defines no KEY_NUMBERS"

    from hfvctl.cli.main import main

    out = tmp_path / "compare"
    rc = main(["compare", "--out", str(out), "--no-figures"])
    capsys.readouterr()
    assert rc == 0, f"hfvctl compare exited with {rc}"
    metrics = json.loads((out / "metrics.json").read_text())

    assert {c: set(by) for c, by in key.items()} == {c: set(by) for c, by in metrics.items()}
    for case, by in metrics.items():
        for controller, m in by.items():
            cli = m["e_V"]["at"]["200"]
            nb = key[case][controller]
            assert _same(nb, cli), (case, controller, nb, cli)


@pytest.mark.slow
def test_notebook04_key_numbers_match_cli(executed, tmp_path):
    key = executed("04_robustness.ipynb")["key_numbers"]
    assert key is not None, "notebook 04 defines no KEY_NUMBERS"
    out = tmp_path / "campaign"
    proc = subprocess.run([sys.executable, "-m", "hfvctl.cli", "campaign", "--n", "6",
                           "--seed", "3", "--cases", "hysteresis", "--controllers", "aatc,catc",
                           "--preset", "tuned", "--dispersion", "10%", "--t-final", "60",
                           "--no-figures", "--out", str(out)], capture_output=True, text=True,
                          timeout=900)
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert set(key) == set(summary)
    for group, nb in key.items():
        cli = summary[group]
        for k in ("runs", "pct_ok", "pct_accurate_velocity", "pct_chattering"):
            assert nb[k] == cli[k], (group, k)
        assert _same(nb["p50_abs_e_V_final"], cli["abs_e_V_final"]["p50"]), group


@pytest.mark.slow
def test_notebook05_numbers_are_those_of_the_built_in_runs(executed):
    key = executed("05_your_own_controller.ipynb")["key_numbers"]
    assert key is not None, "notebook 05 defines no KEY_NUMBERS"
    from hfvctl.sim.scenarios import Scenario, run

    # the notebook's AATC and LQR rows are the library's runs (same settings, deterministic)
    for case in ("ideal", "hysteresis"):
        for name in ("aatc", "lqr"):
            r = run(Scenario(case=case, controller=name, t_final=100.0))
            assert _same(key[f"{case}/{name}"], float(r["e_V"][-1])), (case, name)
    assert all(math.isfinite(v) for v in key.values())
