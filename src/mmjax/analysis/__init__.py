"""Analysis of batches of per-sample metrics (NumPy, SciPy; no JAX, no plotting).

- `statistics`: batch statistics (`batch_statistics`, `summarize`, `result_counts`).
- `failure`: which samples fail a spec, P(failure) with its Clopper–Pearson interval.
- `sweep`: per-point statistics and failures of a sweep, the best point.
- `margins`: robustness margins along an uncertainty scale.
"""
