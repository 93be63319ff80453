"""The typed uncertainty (`mmjax.config.marginals`, `Config.uncertainty`): a new marginal is one class added to
the `MARGINALS` table, and the sampler, the copula, the box and the rare-event space then take it with no
other change; nothing past `mmjax.config` reads the parameter families of ``[uncertainty]`` by string."""

from __future__ import annotations

import dataclasses
import math
import pickle
import re
from pathlib import Path
from typing import ClassVar

import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from mmjax import RunSpec, validate
from mmjax.config import ConfigError
from mmjax.config.marginals import MARGINALS, Marginal, Normal, Range, Uniform, marginal_of
from mmjax.config.schema import NONNEG, Key
from mmjax.engine.box import UncertaintyBox
from mmjax.engine.sampling import draw_samples
from mmjax.search.rare_event import normal_map

N = 2000
SRC = Path(__file__).resolve().parents[1] / "src" / "mmjax"


@dataclasses.dataclass(frozen=True)
class LogUniform(Marginal):
    """A toy marginal: nominal·exp(s·width·(2U − 1)), U ~ U(0, 1)."""

    kind: ClassVar[str] = "loguniform"
    keys: ClassVar[dict[str, Key]] = {"width": Key(NONNEG, None, None, "", "loguniform: half-width of the log")}
    own: ClassVar[tuple[str, ...]] = ("width",)
    width: float = 0.0

    @classmethod
    def check(cls, key, name, spec):
        if "width" not in spec:
            raise ConfigError(f"{key}.width: required for dist = 'loguniform'")
        return {"width": float(spec["width"])}

    def draw(self, ops, key, nominal, s):
        return nominal * ops.exp(s * self.width * (2 * ops.uniform(key, 0.0, 1.0) - 1))

    def of_score(self, ops, nominal, z, s):
        return nominal * ops.exp(s * self.width * (2 * ops.ndtr(z) - 1))

    def box(self, nominal):
        return nominal * math.exp(-self.width), nominal * math.exp(self.width)


@pytest.fixture
def toy(monkeypatch):
    monkeypatch.setitem(MARGINALS, "loguniform", LogUniform)  # the one place


def test_a_toy_marginal_added_to_the_table_alone_is_validated_drawn_boxed_and_mapped(toy):
    params = {"J1": {"dist": "loguniform", "width": 0.3}, "m1": {"dist": "uniform", "rel": 0.2}}
    spec = RunSpec.from_config(validate({"uncertainty": {"params": params}}))
    assert spec.config.uncertainty.params["J1"] == LogUniform(width=0.3)
    nominal = spec.nominal.J1
    d = {k: np.asarray(v) for k, v in draw_samples(spec, jnp.arange(N, dtype=jnp.int32))[1].items()}
    t = np.log(d["param_J1"] / nominal) / 0.3  # U(−1, 1) when drawn as the class says
    assert stats.kstest(t, stats.uniform(-1, 2).cdf).pvalue > 1e-3
    box = UncertaintyBox.of(spec)
    i = box.names.index("param_J1")
    np.testing.assert_allclose([box.lo[i], box.hi[i]], nominal * np.exp([-0.3, 0.3]), rtol=1e-15)
    zmap = normal_map(spec, box)
    assert zmap.kinds[i] == "loguniform" and zmap.kinds[box.names.index("param_m1")] == "uniform"
    x = zmap(np.zeros((3, box.d)) + np.array([[-8.0], [0.0], [8.0]]))[:, i]  # Φ(∓8) ≈ the box's ends
    np.testing.assert_allclose(x, [box.lo[i], nominal, box.hi[i]], rtol=1e-12)
    with pytest.raises(ConfigError, match=r"^uncertainty.params.J1.width: only for dist = 'loguniform'"):
        validate({"uncertainty": {"params": {"J1": {"dist": "uniform", "rel": 0.1, "width": 0.3}}}})
    with pytest.raises(ConfigError, match=r"^uncertainty.params.J1.width: required"):
        validate({"uncertainty": {"params": {"J1": {"dist": "loguniform"}}}})


def test_a_toy_marginal_takes_part_in_the_copula(toy):
    params = {"J1": {"dist": "loguniform", "width": 0.3}, "m1": {"dist": "uniform", "rel": 0.2}}
    corr = {"kind": "rank", "pairs": [["J1", "m1", 0.7]]}
    spec = RunSpec.from_config(validate({"uncertainty": {"params": params, "correlation": corr}}))
    d = {k: np.asarray(v) for k, v in draw_samples(spec, jnp.arange(N, dtype=jnp.int32))[1].items()}
    r = stats.spearmanr(d["param_J1"], d["param_m1"])[0]
    assert abs(math.atanh(r) - math.atanh(0.7)) < 4 * math.sqrt(1.06 / (N - 3))
    t = np.log(d["param_J1"] / spec.nominal.J1) / 0.3  # its marginal kept inside the copula
    assert stats.kstest(t, stats.uniform(-1, 2).cdf).pvalue > 1e-3


def test_the_typed_families_of_a_config():
    raw = {
        "params": {
            "m0": {"dist": "normal", "rel": 0.1, "trunc": 2.0},
            "m1": {"dist": "fixed"},
            "J1": {"dist": "uniform", "rel": 0.2},
        },
        "payload": [0.0, 1.0],
        "correlation": {"kind": "gaussian", "pairs": [["J1", "payload", 0.5]]},
    }
    unc = RunSpec.from_config(validate({"uncertainty": raw})).config.uncertainty
    assert dict(unc.params) == {"m0": Normal(rel=0.1, trunc=2.0), "J1": Uniform(rel=0.2)}  # fixed: not drawn
    assert unc.payload == Range(0.0, 1.0) and unc.params["m0"].truncation == 2.0
    assert unc.correlation.draws == ("param_J1", "payload")
    np.testing.assert_allclose(unc.correlation.cholesky @ unc.correlation.cholesky.T, [[1, 0.5], [0.5, 1]])
    assert marginal_of(dict(unc["params"]["m0"])) == unc.params["m0"]  # the resolved table reads back to it
    again = pickle.loads(pickle.dumps(unc))
    assert again == unc and again.params == unc.params and again.correlation.names == ("J1", "payload")
    with pytest.raises(ConfigError, match=r"^uncertainty.params.m0.dist: "):
        validate({"uncertainty": {"params": {"m0": {"dist": "loguniform"}}}})  # not in the table: refused


# reads of the families by string, what `Config.uncertainty`'s typed values replace: a marginal's keys anywhere,
# a family of an uncertainty section (unc) but the disturbance's (still a table)
STRING_READS = re.compile(
    r"""\[["'](dist|rel|sigma|trunc)["']\]|\.get\(["'](dist|trunc)["']"""
    r"""|unc(ertainty)?(\.get\(|\[)["'](?!disturbance)|\bin unc(ertainty)?\b"""
)


def test_nothing_past_config_reads_the_uncertainty_families_by_string():
    hits = []
    for part in ("core", "analysis", "store", "engine", "search", "jobs"):
        for path in sorted((SRC / part).rglob("*.py")):
            for n, line in enumerate(path.read_text().splitlines(), 1):
                if STRING_READS.search(line):
                    hits.append(f"{path.relative_to(SRC)}:{n}: {line.strip()}")
    assert hits == []
