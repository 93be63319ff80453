"""Every chunk layout stores each sample's own draws beside its own metrics; files of 0.1.0 are refused and repaired.

A property over layouts, through the real Monte Carlo job: chunks in 1, 2 and 4 pieces, one and two
observer variants, a padded last chunk or none, horizons below and above the piece threshold (on 2 and 3
devices: tests/test_layouts_devices.py). The piece rule is lowered (4 rows, 10 steps) so that rollouts
of 20 steps run in pieces: the draws need no long rollout. For every layout, every stored draw equals
the sampler's draw of that global sample index, and for a few random rows every variant's stored
metrics equal a one-sample rollout of the stored draws (`scenario_from_draws`). The ready configs' own
layout (chunk 256 in two pieces, two variants, 1,000 steps: the real thresholds) is checked too, and a
file and a journal that mmjax 0.1.0 wrote of it (tests/data/mmjax-0.1.0) are refused and repaired.
"""

from __future__ import annotations

import functools
import json
import shutil
from pathlib import Path

import jax
import numpy as np
import pytest
from results_files import equal_files

import mmjax
from mmjax import RunSpec, validate
from mmjax.config import Config, from_json, to_json
from mmjax.core.rollout import rollout
from mmjax.domain.catalog import ANGLE_METRICS
from mmjax.engine import chunks
from mmjax.engine.box import scenario_from_draws
from mmjax.jobs.repair import draws_function, sampler_draws
from mmjax.store.montecarlo import read_mc

PIECE_ROWS, PIECE_MIN_STEPS = 4, 10  # the piece rule, lowered: chunks of 8 and 16 rows run in 2 and 4 pieces
HORIZONS = {"short": 0.006, "long": 0.02}  # 6 and 20 steps of 1 ms: below and above PIECE_MIN_STEPS
VARIANTS = {"one": ["ndo"], "two": ["ndo", "none"]}


def layout_config(pieces: int, variants: str, padded: bool, horizon: str, devices: int = 1) -> dict:
    """A small Monte Carlo config whose chunks are `pieces` × PIECE_ROWS rows (in pieces at the long horizon)."""
    chunk = pieces * PIECE_ROWS
    samples = 3 * chunk * devices + (3 if padded else 0)  # three groups of chunks, and a short last chunk
    h = HORIZONS[horizon]
    return validate(
        {
            "run": {"name": "layout", "seed": 5},
            "simulation": {"horizon": h, "transient": h / 2},
            "output": {"record_every": 2},
            "mc": {"samples": samples, "chunk_size": chunk, "observers": VARIANTS[variants]},
            "uncertainty": {
                "params": {"m1": {"dist": "uniform", "rel": 0.2}, "J2": {"dist": "lognormal", "sigma": 0.1}},
                "payload": [0.0, 1.0],
                "q0": [0.0, 0.05, 0.05],
                "disturbance": {"multisine": {"modes": 2}, "bias": [-1.0, 1.0]},
            },
        }
    )


# every long-horizon layout runs calls of PIECE_ROWS rows (one compiled program per variant); at the short
# horizon the chunk of 4 pieces' size runs as one call of its 16 rows
CASES = [(p, v, pad, "long") for p in (1, 2, 4) for v in VARIANTS for pad in (False, True)]
CASES += [(4, v, pad, "short") for v in VARIANTS for pad in (False, True)]


# the sampler and the rollout do not depend on [mc]: one compiled function per horizon (and variant)
def _without_mc(cfg: Config) -> str:
    cfg = cfg.to_dict()
    return to_json({**cfg, "mc": {**cfg["mc"], "samples": 1, "chunk_size": 1, "observers": ["ndo"]}})


@functools.cache
def _one_sample_rollout(config_json: str, variant: str):
    """jitted ``draws -> metrics``: one rollout of the scenario a draws dict describes."""
    spec = RunSpec.from_config(validate(from_json(config_json)))
    system, base = spec.system(variant=variant), spec.scenario()
    return jax.jit(lambda draws: rollout(system, scenario_from_draws(spec, draws, base), spec.params).metrics)


@functools.cache
def _sampler(config_json: str):
    """`draws_function` of a config: the sampler's draws, compiled once per config but [mc]."""
    return draws_function(RunSpec.from_config(validate(from_json(config_json))))


def check_file(path, rows: int = 3) -> None:
    """Every stored draw is the sampler's draw of its sample index, and `rows` random rows' stored metrics
    are a one-sample rollout of their stored draws (every variant)."""
    data = read_mc(path)
    n = data.n_samples
    assert data.complete
    want = sampler_draws(_sampler(_without_mc(data.cfg)), np.arange(n), 64)
    assert set(data.draws) == set(want)
    for k, v in want.items():
        bad = np.flatnonzero(np.any(data.draws[k].reshape(n, -1) != np.asarray(v).reshape(n, -1), axis=1))
        assert bad.size == 0, f"draws/{k}: {bad.size} of {n} rows are not their sample's draw, first {bad[:8]}"
    key = _without_mc(data.cfg)
    for i in np.random.default_rng(n).choice(n, rows, replace=False):
        draws = {k: v[i] for k, v in data.draws.items()}
        for variant in data.cfg.mc.observers:
            got = _one_sample_rollout(key, variant)(draws)
            for m in ("rms_z1", "rms_total_late", "peak_tau"):
                np.testing.assert_allclose(
                    data.metrics[variant][m][i],
                    np.asarray(got[m]),
                    rtol=1e-12,
                    atol=1e-300,
                    err_msg=f"{variant}/{m} of sample {i}",
                )


@pytest.fixture
def lowered_pieces(monkeypatch):
    monkeypatch.setattr(chunks, "PIECE_ROWS", PIECE_ROWS)
    monkeypatch.setattr(chunks, "PIECE_MIN_STEPS", PIECE_MIN_STEPS)


IDS = [f"{p}pieces-{v}-{'padded' if pad else 'whole'}-{h}" for p, v, pad, h in CASES]


@pytest.mark.parametrize("pieces, variants, padded, horizon", CASES, ids=IDS)
def test_every_layout_stores_each_samples_own_draws(lowered_pieces, tmp_path, pieces, variants, padded, horizon):
    cfg = layout_config(pieces, variants, padded, horizon)
    layout = chunks.layout_for(cfg["mc"]["samples"], cfg["mc"]["chunk_size"], RunSpec.from_config(cfg).n_steps)
    assert layout.pieces == (pieces if horizon == "long" else 1)
    assert (layout.n_valid(layout.n_chunks - 1) < layout.chunk_size) == padded
    res = mmjax.monte_carlo(cfg, out=tmp_path, progress=False, report=False)
    check_file(res.path)


# the ready configs' layout at their real thresholds: chunks of 256 in two pieces of 128, two variants, 1,000
# steps (tests/data/mmjax-0.1.0 holds what mmjax 0.1.0 wrote of this config)
READY_LAYOUT = validate(
    {
        "run": {"name": "ready-layout", "seed": 3},
        "simulation": {"horizon": 1.0, "transient": 0.5},
        "mc": {"samples": 300, "chunk_size": 256, "observers": ["ndo", "none"]},
        "uncertainty": {"params": {"m0": {"dist": "uniform", "rel": 0.2}}, "payload": [0.0, 1.0]},
    }
)


@pytest.fixture(scope="module")
def ready_layout_file(tmp_path_factory):
    out = tmp_path_factory.mktemp("ready")
    return mmjax.monte_carlo(READY_LAYOUT, out=out, progress=False, report=False).path


def test_the_ready_layout_runs_in_pieces_and_stores_each_samples_own_draws(ready_layout_file):
    spec = RunSpec.from_config(READY_LAYOUT)
    assert chunks.layout_for(300, 256, spec.n_steps).pieces == 2  # the real thresholds
    check_file(ready_layout_file, rows=2)


# ----------------------------------------------------------------------------- files that mmjax 0.1.0 wrote

OLD = Path(__file__).parent / "data" / "mmjax-0.1.0"  # READY_LAYOUT as 0.1.0 wrote it (see make.py there)


def test_a_file_of_0_1_0_is_refused_with_the_repair_hint(tmp_path, capsys):
    from mmjax.cli import main
    from mmjax.store.files import ResultsFileError

    path = tmp_path / "mc.h5"
    shutil.copyfile(OLD / "file" / "mc.h5", path)
    before = path.read_bytes()
    hint = rf"{path}: its draws/\* are wrong in 128 of 300 samples .*mmjax 0\.1\.0.* `mmjax repair {path}`"
    for read in (
        read_mc,
        mmjax.load,
        lambda p: mmjax.merge([p], tmp_path / "merged.h5"),
        lambda p: mmjax.report(p, tmp_path / "report"),
    ):
        with pytest.raises(ResultsFileError, match=hint):
            read(path)
    assert main(["sensitivity", str(path), "--out", str(tmp_path / "s")]) == 3
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and f"mmjax repair {path}" in err
    assert path.read_bytes() == before and not (tmp_path / "merged.h5").exists()


def test_repair_makes_a_0_1_0_file_equal_to_a_fixed_one(ready_layout_file, tmp_path, capsys):
    """`mmjax repair`: the draws rebuilt from the sampler, the rows that were right unchanged bit for bit, the
    repair recorded; every dataset then equals the file this version writes of the same config. A second
    repair, and a file the fault never touched, are refused unchanged."""
    from mmjax.cli import main
    from mmjax.store.montecarlo import DrawsFault

    path = tmp_path / "mc.h5"
    shutil.copyfile(OLD / "file" / "mc.h5", path)
    old = read_mc(path, allow_draws_fault=True)
    source = DrawsFault(256, 2, 2).source_rows(300)
    assert np.array_equal(source[128:256], np.arange(128)) and np.array_equal(source[256:], np.arange(256, 300))
    np.testing.assert_array_equal(old.draws["param_m0"][128:256], old.draws["param_m0"][:128])  # the fault
    assert main(["repair", str(path)]) == 0
    assert "draws rebuilt in 128 of 300 samples" in capsys.readouterr().out
    new = read_mc(path)
    right = source == np.arange(300)
    for k, v in old.draws.items():
        np.testing.assert_array_equal(new.draws[k][right], v[right], err_msg=k)
    assert "mmjax 0.1.0" in new.attrs["draws_repaired"]
    assert mmjax.load(path).provenance["draws_repaired"] == new.attrs["draws_repaired"]
    fixed = read_mc(ready_layout_file)
    for k, v in fixed.draws.items():
        np.testing.assert_array_equal(new.draws[k], v, err_msg=k)
    for variant, metrics in fixed.metrics.items():  # bitwise on the machine that made the old file
        assert set(metrics) - set(new.metrics[variant]) == set(ANGLE_METRICS)  # computed since 0.1.0
        for k, v in metrics.items():
            if k not in ANGLE_METRICS:
                np.testing.assert_allclose(new.metrics[variant][k], v, rtol=1e-13, err_msg=f"{variant}/{k}")
    check_file(path, rows=1)
    merged = mmjax.merge([path], tmp_path / "merged.h5")  # a repaired file merges into a readable one
    assert merged.complete and "draws_repaired" in merged.provenance
    after, written = path.read_bytes(), ready_layout_file.read_bytes()
    for p in (path, ready_layout_file):  # already repaired; written by this version
        assert main(["repair", str(p)]) == 2
        err = capsys.readouterr().err
        assert err.startswith(f"mmjax: {p}: its draws are stored in their rows") and "nothing was changed" in err
    assert path.read_bytes() == after and ready_layout_file.read_bytes() == written


def test_a_journal_of_0_1_0_is_repaired_when_the_run_resumes(ready_layout_file, tmp_path):
    """A run that 0.1.0 left half done (its first chunk in the journal, with the faulty draws) resumed by this
    version: the journal's draws are rebuilt first, and the file equals an uninterrupted run's."""
    out = tmp_path / "resumed"
    shutil.copytree(OLD / "journal", out)
    res = mmjax.monte_carlo(READY_LAYOUT, out=out, progress=False, report=False)
    assert res.times.chunks_run == 1
    # max_angle_step is newer than the 0.1.0 chunk: NaN in its rows (not computed), the chunk run now's equal
    newer = [f"{v}/metrics/{k}" for v in Config.of(READY_LAYOUT).variant_names for k in ANGLE_METRICS]
    equal_files(res.path, ready_layout_file, skip=newer)
    resumed, fresh = read_mc(res.path), read_mc(ready_layout_file)
    size = resumed.chunk_size
    for v in resumed.metrics:
        assert np.isnan(resumed.metrics[v]["max_angle_step"][:size]).all()
        np.testing.assert_array_equal(
            resumed.metrics[v]["max_angle_step"][size:], fresh.metrics[v]["max_angle_step"][size:]
        )
    meta = json.loads((out / "mc.chunks" / "meta.json").read_text())
    assert "rebuilt" in meta["draws_repaired"]
