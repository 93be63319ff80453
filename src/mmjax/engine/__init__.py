"""The engine: the run spec resolved once from a config (`spec`), the per-sample samplers
(`sampling`), and the one batch runner (`runner`: chunks, one per device, the journal, the lock,
progress, atomic assembly) that Monte Carlo runs, sweeps and tuning validation go through.
"""
