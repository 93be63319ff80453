"""The jobs, each a thin layer over the engine: `simulate`, `montecarlo`, `sweep`, `tune`."""
