"""The engine: the run spec resolved once from a config (`spec`), the per-sample samplers
(`sampling`), and the one batch runner that Monte Carlo runs, sweeps, tuning validation and the box
designs go through: the row functions, sharded over the local devices (`rows`), the chunk layout
(`chunks`), the compiled chunk functions (`compiled`, on disk: `programs`), the output folder and its
lock (`output`, `lock`), and the run loop with the journal, progress and atomic assembly (`batch`,
`journal`, `progress`).
"""
