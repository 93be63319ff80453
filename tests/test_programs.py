"""The program cache (mmjax.engine.programs): exact keys, a warm start that neither traces nor changes a bit,
damaged files traced again, and the tuning programs keyed by everything they depend on."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mmjax.core.linalg import spd_solve
from mmjax.domain.choices import Switching
from mmjax.engine import programs
from mmjax.engine.programs import NoKey, compile_cached, eval_shape_cached, fingerprint
from mmjax.search.tuning.objective import Objective


@dataclasses.dataclass(frozen=True)
class UserParams:
    gain: float


def user_function(x):
    return x


def Knob(gain, name="a"):  # noqa: N802  (a static key made of mmjax's own types)
    return (Objective(W=(gain,), window="late" if name == "a" else "all"), Switching.SAT)


def test_fingerprint_is_exact_and_refuses_what_it_cannot_name():
    assert fingerprint(Knob(0.1)) == fingerprint(Knob(0.1))
    assert fingerprint(Knob(0.1)) != fingerprint(Knob(0.1 + 2**-56))  # floats bit for bit
    assert fingerprint(Knob(1.0, "a")) != fingerprint(Knob(1.0, "b"))
    assert fingerprint({"b": 1, "a": [1, 2]}) == fingerprint({"a": [1, 2], "b": 1})
    assert fingerprint((1, 2)) != fingerprint([1, 2])
    assert fingerprint(np.arange(3.0)) != fingerprint(np.arange(3.0) + 1e-12)
    assert fingerprint(jnp.arange(3.0)) == fingerprint(np.arange(3.0))
    assert "mmjax.core.linalg.spd_solve" in fingerprint(spd_solve)
    y = 2.0
    # closures, lambdas, and code that is not mmjax's (its source is not in the key) have no exact key
    for obj in (lambda x: x, lambda x: x * y, object(), UserParams(1.0), user_function, [Knob(1.0), object()]):
        with pytest.raises(NoKey):
            fingerprint(obj)


@pytest.fixture
def cache(tmp_path, monkeypatch):
    """An empty program cache folder, and no program compiled in this process yet."""
    monkeypatch.setenv("MMJAX_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(programs, "_COMPILED", type(programs._COMPILED)())
    return tmp_path / "programs"


def _program(traces):
    def f(x, p):
        traces.append(1)
        return {"y": jnp.sin(x) * p["a"] + p["b"], "n": jnp.sum(x > 0)}

    return f


ARGS = (jnp.linspace(-1.0, 1.0, 7), {"a": jnp.float64(2.0), "b": jnp.float64(0.5)})


def test_a_warm_start_loads_the_program_without_tracing_and_gives_the_same_bits(cache, monkeypatch):
    traces = []
    first = compile_cached(_program(traces), ARGS, Knob(1.0), "test")
    assert len(traces) == 1 and len(list(cache.glob("test-*.program"))) == 1
    assert compile_cached(_program(traces), ARGS, Knob(1.0), "test") is first  # in-process: the same call
    monkeypatch.setattr(programs, "_COMPILED", type(programs._COMPILED)())  # as a new process
    warm = compile_cached(_program(traces), ARGS, Knob(1.0), "test")
    assert len(traces) == 1  # loaded, not traced
    x = (jnp.linspace(-2.0, 2.0, 7), {"a": jnp.float64(3.0), "b": jnp.float64(-1.0)})
    want = jax.jit(_program([]))(*x)
    for got in (first(*x), warm(*x)):
        assert got.keys() == want.keys()
        for k in want:
            np.testing.assert_array_equal(got[k], want[k])
    # another key, another program
    compile_cached(_program(traces), ARGS, Knob(2.0), "test")
    assert len(traces) == 2 and len(list(cache.glob("test-*.program"))) == 2


def test_a_damaged_program_file_is_traced_again_and_replaced(cache, monkeypatch):
    traces = []
    compile_cached(_program(traces), ARGS, Knob(1.0), "test")
    (path,) = cache.glob("test-*.program")
    path.write_bytes(b"not a program")
    monkeypatch.setattr(programs, "_COMPILED", type(programs._COMPILED)())
    f = compile_cached(_program(traces), ARGS, Knob(1.0), "test")
    assert len(traces) == 2 and path.stat().st_size > 100
    np.testing.assert_array_equal(f(*ARGS)["y"], jnp.sin(ARGS[0]) * 2.0 + 0.5)
    assert not list(cache.glob("*.tmp"))


def test_without_a_cache_folder_or_an_exact_key_nothing_is_written(tmp_path, monkeypatch):
    monkeypatch.setattr(programs, "_COMPILED", type(programs._COMPILED)())
    monkeypatch.setenv("MMJAX_CACHE_DIR", "off")
    traces = []
    assert compile_cached(_program(traces), ARGS, Knob(1.0), "test")(*ARGS)["n"] == 3
    monkeypatch.setenv("MMJAX_CACHE_DIR", str(tmp_path))
    user = UserParams(1.0)  # a key that cannot be named exactly: kept in this process only, by equality
    first = compile_cached(_program(traces), ARGS, user, "test")
    assert compile_cached(_program(traces), ARGS, UserParams(1.0), "test") is first
    compile_cached(_program(traces), ARGS, UserParams(2.0), "test")
    assert len(traces) == 3 and not (tmp_path / "programs").exists()


def test_shapes_are_kept_like_programs(cache, monkeypatch):
    traces = []
    want = jax.eval_shape(_program([]), *ARGS)
    assert eval_shape_cached(_program(traces), ARGS, Knob(1.0), "test") == want
    assert eval_shape_cached(_program(traces), ARGS, Knob(1.0), "test") == want
    assert len(traces) == 1


def test_the_tuning_program_key_names_the_problem_and_the_optimizer_settings(tune_setup):
    """Every setting of [tune] that reaches the compiled training step changes its key."""
    problem, spec, args = tune_setup
    digest = lambda p, s: programs.program_key("tune-train", (p, s, 10), args)  # noqa: E731
    base = digest(problem, spec)
    assert base == digest(problem, dataclasses.replace(spec))
    assert base != digest(problem, dataclasses.replace(spec, learning_rate=spec.learning_rate * 1.000001))
    assert base != digest(problem, dataclasses.replace(spec, clip_norm=2.0))
    assert base != digest(dataclasses.replace(problem, checkpoint_every=50), spec)
    sys2 = dataclasses.replace(problem.system, dt=problem.system.dt * 0.5)
    assert base != digest(dataclasses.replace(problem, system=sys2), spec)


@pytest.fixture(scope="module")
def tune_setup():
    from mmjax import RunSpec, validate
    from mmjax.engine.sampling import draw_samples
    from mmjax.search.tuning import make_problem

    cfg = validate({"tune": {"gains": ["k", "L0"], "train_samples": 2, "horizon": 0.05, "transient": 0.02}})
    plan = RunSpec.from_config(cfg)
    scen, _ = jax.jit(lambda i: draw_samples(plan, i))(jnp.arange(2, dtype=jnp.int32))
    problem = make_problem(plan)
    return problem, plan.config.tune, (problem.param.init(plan.params), plan.params, scen)
