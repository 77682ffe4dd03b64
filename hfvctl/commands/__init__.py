"""One module per CLI command that has grown its own options (as pip's ``commands``
package does); each has ``add_parser(sub)`` and its ``cmd_*`` function. The older
commands still live in :mod:`hfvctl.cli`."""


def workers_of(args) -> int:
    """The worker count of ``--workers`` / ``--scheduler`` (default min(2, CPUs)), checked:
    ``--workers`` sizes a local pool or cluster, not a running scheduler's."""
    import os

    if args.workers is not None and args.workers < 1:
        raise ValueError(f"--workers must be >= 1, got {args.workers}")
    if args.scheduler not in (None, "local") and args.workers is not None:
        raise ValueError("--workers sizes a local process pool or local Dask cluster; with "
                         f"--scheduler {args.scheduler} the cluster's own workers run the tasks")
    if args.scheduler is not None:
        from hfvctl.campaign import _require_dask

        _require_dask()
    return args.workers or max(1, min(2, os.cpu_count() or 1))
