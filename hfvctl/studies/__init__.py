"""Studies over many runs: the store, the executor, dispersions, requirements, campaign,
worst case, tune, the paper's comparison, figures."""
