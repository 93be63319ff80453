"""In sampled mode the observer is integrated by forward Euler over the control period Ts, stable where
Ts · rate < 2 for its fastest error mode. The run spec refuses a period past the bound all along the
reference (before anything compiles), warns past it on part, and is silent below it."""

from __future__ import annotations

import logging

import jax
import numpy as np
import pytest

from mmjax import ConfigError, RunSpec, float64_scope, validate
from mmjax.core.baselines import ESO
from mmjax.core.observer import NDO
from mmjax.core.rollout import rollout


def sampled(period: int, **extra) -> dict:
    """The paper's scenario over 1.2 s in sampled mode at dt = 1 ms, control period `period` steps."""
    sim = {"horizon": 1.2, "transient": 0.6, "mode": "sampled", "control_period": period}
    return {"simulation": sim, "output": {"compare_without_observer": False}, **extra}


def test_error_rates_against_hand_computation():
    mass = np.array([[1.0, 0.0], [0.0, 2.0]])
    assert NDO.error_rate({"L0": np.array([2.0, 3.0])}, mass) == pytest.approx(2.0)  # eig diag(L0) M⁻¹: 2, 1.5
    coupled = np.array([[2.0, 1.0], [1.0, 2.0]])  # L0 = 3 I: 3 · eig(M⁻¹) = 3 / {1, 3}
    assert NDO.error_rate({"L0": np.array([3.0, 3.0])}, coupled) == pytest.approx(3.0)
    assert ESO.error_rate({"omega_o": np.array(80.0)}, coupled) == 80.0


def test_both_sides_of_the_bound(caplog):
    """The paper's defaults over 1.2 s: the NDO's fastest mode runs from 273 to 523 /s along the reference,
    so Ts < 3.82 ms is stable everywhere and Ts ≥ 7.33 ms nowhere."""
    lo, hi = RunSpec.from_config(validate(sampled(1))).observer_error_rates()["ndo"]
    assert 265 < lo < 280 and 515 < hi < 530
    with caplog.at_level(logging.WARNING, logger="mmjax"):
        RunSpec.from_config(validate(sampled(3)))  # 3 ms · 523 /s = 1.57 < 2
    assert not caplog.records
    with caplog.at_level(logging.WARNING, logger="mmjax"):
        RunSpec.from_config(validate(sampled(4)))  # 4 ms · 523 /s = 2.09: unstable on part of the reference
    assert len(caplog.records) == 1 and "Ts < 3.82 ms" in caplog.records[0].getMessage()
    with pytest.raises(ConfigError, match=r"^simulation\.control_period: .*Ts = 8 ms.* Ts < 7\.33 ms somewhere"):
        RunSpec.from_config(validate(sampled(8)))  # 8 ms · 273 /s = 2.2 everywhere
    eso = sampled(30, observer={"kind": "eso"}, mc={"observers": ["none"]})  # ESO error modes at −80 /s: Ts < 25 ms
    with pytest.raises(ConfigError, match=r"observer 'eso' .* Ts = 30 ms"):
        RunSpec.from_config(validate(eso))
    RunSpec.from_config(validate(sampled(20, observer={"kind": "eso"}, mc={"observers": ["none"]})))


def test_the_refused_period_does_fail_when_run_anyway():
    """allow_unstable runs it: the estimate oscillates and the tracking error is orders above Ts = 1 ms's."""
    with float64_scope():
        spec = RunSpec.from_config(validate(sampled(8, controller={"allow_unstable": True})))
        m = jax.jit(lambda s, g: rollout(spec.system(), s, g).metrics)(spec.scenario(), spec.params)
    assert float(m["rms_total_late"]) > 0.1 and float(np.max(m["peak_tau"])) > 1e4
