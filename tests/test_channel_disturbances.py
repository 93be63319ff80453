"""Random disturbances with a range per channel (``[uncertainty.disturbance]``): a base force and a wrist torque
differ by orders of magnitude. A shared range draws exactly what the same range repeated per channel draws."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mmjax import RunSpec, validate
from mmjax.config.schema import ConfigError
from mmjax.engine.box import UncertaintyBox
from mmjax.engine.sampling import draw_samples

SHARED = {
    "bias": [-1.0, 1.0],
    "multisine": {"modes": 2, "amplitude": [0.0, 2.0], "frequency": [0.5, 5.0]},
    "steps": {"count": 1, "height": [-1.0, 1.0], "time": [0.0, 0.2]},
    "noise": {"modes": 4, "cutoff": 20.0, "std": 0.2},
}
# cart2link: channel 0 the base (N), 1 and 2 the joints (N m); ranges decades apart
PER_CHANNEL = {
    "bias": [[-100.0, 100.0], [-1.0, 1.0], [-0.01, 0.01]],
    "multisine": {
        "modes": 2,
        "amplitude": [[10.0, 20.0], [0.0, 1.0], [0.0, 0.001]],
        "frequency": [[0.5, 1.0], [2.0, 3.0], [50.0, 60.0]],
    },
    "steps": {
        "count": 2,
        "height": [[5.0, 6.0], [-1.0, 0.0], [0.0, 0.01]],
        "time": [[0.0, 0.05], [0.1, 0.15], [0.15, 0.2]],
    },
    "noise": {"modes": 4, "cutoff": [1.0, 10.0, 100.0], "std": [3.0, 0.2, 0.0]},
}


def spec_of(disturbance):
    return RunSpec.from_config(
        validate({"simulation": {"horizon": 0.2, "transient": 0.1}, "uncertainty": {"disturbance": disturbance}})
    )


@pytest.fixture(scope="module")
def per_channel():
    spec = spec_of(PER_CHANNEL)
    scenario, draws = jax.jit(lambda i: draw_samples(spec, i))(jnp.arange(64, dtype=jnp.int32))
    return spec, scenario, {k: np.asarray(v) for k, v in draws.items()}


def test_a_shared_range_draws_as_the_same_range_per_channel():
    def repeat(v):
        return [v] * 3 if isinstance(v, list) else [float(v)] * 3

    same = {
        k: (
            repeat(v)
            if not isinstance(v, dict)
            else {kk: (vv if kk in ("modes", "count") else repeat(vv)) for kk, vv in v.items()}
        )
        for k, v in SHARED.items()
    }
    idx = jnp.arange(8, dtype=jnp.int32)
    (sa, da), (sb, db) = (draw_samples(spec_of(d), idx) for d in (SHARED, same))
    assert set(da) == set(db) and len(da) >= 7
    for k in da:
        np.testing.assert_array_equal(np.asarray(da[k]), np.asarray(db[k]), err_msg=k)
    for a, b in zip(jax.tree.leaves(sa.plant.disturbance), jax.tree.leaves(sb.plant.disturbance), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_each_channel_draws_in_its_own_range(per_channel):
    spec, scenario, d = per_channel
    for key, ranges in (
        ("dist_bias", PER_CHANNEL["bias"]),
        ("multisine_amplitude", PER_CHANNEL["multisine"]["amplitude"]),
        ("multisine_frequency", PER_CHANNEL["multisine"]["frequency"]),
        ("step_height", PER_CHANNEL["steps"]["height"]),
        ("step_time", PER_CHANNEL["steps"]["time"]),
    ):
        for i, (lo, hi) in enumerate(ranges):
            x = d[key][:, i]
            assert np.all((x >= lo) & (x <= hi)), (key, i)
            assert x.max() - x.min() > 0.5 * (hi - lo), (key, i)  # spread over its range, not another's
    for i, cutoff in enumerate(PER_CHANNEL["noise"]["cutoff"]):
        w = d["noise_frequency"][:, i]
        assert np.all((w >= 0) & (w <= cutoff)) and w.max() > 0.5 * cutoff
    # the noise's modes carry std_i·√(2/modes) each: Σ a²/2 = std_i² per channel
    amp = np.asarray(scenario.plant.disturbance.sine_amplitude)  # (B, n, 1 + 2 + 4): base, multi-sine, noise
    power = np.broadcast_to(np.square(PER_CHANNEL["noise"]["std"]), (64, 3))
    np.testing.assert_allclose(0.5 * np.sum(amp[:, :, -4:] ** 2, axis=-1), power, rtol=1e-14)


def test_the_box_has_each_channel_s_range(per_channel):
    spec, _, _ = per_channel
    box = UncertaintyBox.of(spec)
    lo, hi = dict(zip(box.names, box.lo, strict=True)), dict(zip(box.names, box.hi, strict=True))
    for i, (a, b) in enumerate(PER_CHANNEL["bias"]):
        assert (lo[f"dist_bias[{i}]"], hi[f"dist_bias[{i}]"]) == (a, b)
    for i, (a, b) in enumerate(PER_CHANNEL["multisine"]["amplitude"]):
        assert (lo[f"multisine_amplitude[{i},1]"], hi[f"multisine_amplitude[{i},1]"]) == (a, b)
    for i, c in enumerate(PER_CHANNEL["noise"]["cutoff"]):
        assert hi[f"noise_frequency[{i},3]"] == c
    for i, (a, b) in enumerate(PER_CHANNEL["steps"]["time"]):
        assert (lo[f"step_time[{i},0]"], hi[f"step_time[{i},0]"]) == (a, b)


@pytest.mark.parametrize(
    ("disturbance", "message"),
    [
        ({"bias": [[-1.0, 1.0], [-1.0, 1.0]]}, "uncertainty.disturbance.bias: expected [lo, hi] or 3 of them"),
        (
            {"multisine": {"amplitude": [[0.0, 1.0]] * 4}},
            "uncertainty.disturbance.multisine.amplitude: expected "
            "[lo, hi] or 3 of them (one per channel of the model), got 4",
        ),
        ({"steps": {"height": [[0.0, 1.0]] * 2}}, "uncertainty.disturbance.steps.height: expected [lo, hi] or 3"),
        ({"noise": {"std": [0.1, 0.2]}}, "uncertainty.disturbance.noise.std: expected a number or 3 of them"),
        ({"noise": {"cutoff": [1.0, 0.0, 2.0]}}, "uncertainty.disturbance.noise.cutoff[1]: must be a positive"),
        (
            {"multisine": {"amplitude": [[0.0, 1.0], [-1.0, 1.0], [0.0, 1.0]]}},
            "uncertainty.disturbance.multisine.amplitude[1][0]: must be a non-negative",
        ),
        (
            {"steps": {"height": [[0.0, 1.0], [1.0, 0.0], [0.0, 1.0]]}},
            "uncertainty.disturbance.steps.height[1]: expected lo <= hi",
        ),
    ],
)
def test_a_per_channel_list_of_the_wrong_length_is_one_line(disturbance, message):
    with pytest.raises(ConfigError) as e:
        validate({"uncertainty": {"disturbance": disturbance}})
    assert str(e.value).startswith(message) and "\n" not in str(e.value)


def test_the_schema_says_per_channel():
    from mmjax.config.uncertainty import DISTURBANCE_KEYS, MULTISINE_KEYS, NOISE_KEYS, STEP_KEYS

    for keys, names in (
        (DISTURBANCE_KEYS, ("bias",)),
        (MULTISINE_KEYS, ("amplitude", "frequency")),
        (STEP_KEYS, ("height", "time")),
        (NOISE_KEYS, ("cutoff", "std")),
    ):
        for k in names:
            assert "per channel" in keys[k].kind and keys[k].unit and keys[k].meaning
