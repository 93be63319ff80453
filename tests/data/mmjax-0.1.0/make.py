"""How the files here were made: by mmjax 0.1.0 (commit eba02d7), which had the stored-draws fault.

    git worktree add /tmp/old eba02d7 && python tests/data/mmjax-0.1.0/make.py

then /tmp/faulty/file/mc.h5 and /tmp/faulty/journal/mc.chunks/{meta.json,chunk_000000.npz} copied here
(tests/test_layouts.py; READY_LAYOUT there is this config).
"""

import sys

sys.path.insert(0, "/tmp/old/src")

import mmjax  # noqa: E402

assert mmjax.__file__.startswith("/tmp/old"), mmjax.__file__

RAW = {
    "run": {"name": "ready-layout", "seed": 3},
    "simulation": {"horizon": 1.0, "transient": 0.5},
    "mc": {"samples": 300, "chunk_size": 256, "observers": ["ndo", "none"]},
    "uncertainty": {"params": {"m0": {"dist": "uniform", "rel": 0.2}}, "payload": [0.0, 1.0]},
}
mmjax.monte_carlo(mmjax.validate(RAW), out="/tmp/faulty/file", progress=False, report=False)
mmjax.monte_carlo(mmjax.validate(RAW), out="/tmp/faulty/journal", progress=False, report=False, max_chunks=1)
