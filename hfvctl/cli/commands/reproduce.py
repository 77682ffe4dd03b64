"""``hfvctl reproduce``: everything the paper shows."""

from __future__ import annotations

from pathlib import Path

from hfvctl.cli.commands.compare import _comparison, comparison_parser
from hfvctl.cli.options import (
    _write_json,
)


def cmd_reproduce(args) -> int:
    from hfvctl._io import atomic_write_text
    from hfvctl.blocks.reference import analyze_filter
    from hfvctl.loop.stability import local_stability
    from hfvctl.model.trim import table1_comparison
    from hfvctl.studies.figures import figure_actuators, save_figure

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    print(f"wrote {save_figure(figure_actuators(), out / 'fig1_actuators.png')}")
    rows = table1_comparison()
    lines = [f"{'state':<10}{'unit':<20}{'paper':>12}{'hfvctl':>14}{'difference':>13}"]
    for r in rows:
        lines.append(f"{r['state']:<10}{r['unit']:<20}{r['paper']:>12.6g}{r['hfvctl']:>14.6g}"
                     f"{r['difference']:>13.3g}")
    table1 = "\n".join(lines) + "\n"
    atomic_write_text(out / "table1.txt", table1)
    print("Table 1 (initial states): paper vs this model's trim\n" + table1)
    stab = {p: local_stability(p) for p in ("paper", "tuned")}
    _write_json(out / "stability.json", {p: {"stable": s.stable, "eigenvalues": s.as_rows()}
                                         for p, s in stab.items()})
    for p, s in stab.items():
        worst = max(s.eigenvalues.real)
        print(f"preset {p}: proportional loop {'stable' if s.stable else 'UNSTABLE'} "
              f"(largest real part {worst:+.3g} 1/s)")
    _write_json(out / "filters.json", analyze_filter().as_dict())
    return _comparison(args, out)


def add_parser(sub) -> None:
    comparison_parser(sub, "reproduce", cmd_reproduce)
