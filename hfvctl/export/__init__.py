"""From design to flight computer: a controller as a discrete step at a fixed rate
(:mod:`hfvctl.export.discrete`), as self-contained C (:mod:`hfvctl.export.ccode`),
flying the continuous vehicle (:mod:`hfvctl.export.sil`) and as an FMU
(:mod:`hfvctl.export.fmu`); :func:`hfvctl.export.build.build_export` is what
``hfvctl export`` runs."""
