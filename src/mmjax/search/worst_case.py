"""The worst-case search: the point of the uncertainty box that maximizes a metric of the nonlinear closed loop.

1. **Starts** (`start_points`): box corners, a scrambled Sobol sequence and uniform random points,
   in box coordinates u ∈ [0, 1]^d (`mmjax.engine.box.UncertaintyBox`).
2. **Search** (`ascent_function`, `multistart_ascent`): projected gradient ascent with optax Adam from
   every start at once (vmapped), through the differentiable rollout with the search's smoothing
   (``sign`` -> ``tanh`` as in tuning, `mmjax.core.law.gradient_law`), over the search horizon; after
   every step u is clipped back into [0, 1] (the search never leaves the box). Each start keeps its
   best point.
3. **Polish** (`polish`): the best point, alone, with a smaller learning rate.
4. **Re-evaluation** (`evaluate_points`, `worst_of`): every start's best point and the polished one with
   the configured law and horizon through the batch runner (`mmjax.engine.box.point_function`); the
   worst of them is the worst case, and a start *converged* to it when its value is within
   ``converge_tol`` of it.
5. **Baseline** (`baseline_values`): Monte Carlo chunks of the configured uncertainty, run until they
   have taken the search's wall time (compilation excluded on both sides).

The ``worst`` job around it (journal phases, replay, results file) is `mmjax.jobs.worst`.
"""

from __future__ import annotations

import dataclasses
import itertools
import time
import warnings
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
from scipy.stats import qmc

from mmjax.analysis.statistics import worst_index
from mmjax.config.sections import WorstSection
from mmjax.config.tune import AUTO_FORWARD_MAX
from mmjax.config.worst import FAILURE_TARGET, parse_target
from mmjax.core.law import gradient_law
from mmjax.core.rollout import rollout
from mmjax.domain.catalog import PER_CHANNEL_METRICS
from mmjax.domain.specs import FailureSpec
from mmjax.engine.batch import collect, group_of
from mmjax.engine.box import UncertaintyBox, point_program, scenario_from_draws
from mmjax.engine.chunks import ChunkLayout, mc_layout
from mmjax.engine.compiled import chunk_function, compile_chunk
from mmjax.engine.programs import compile_cached
from mmjax.engine.rows import mc_arguments
from mmjax.engine.spec import RunSpec
from mmjax.search import gradients


@dataclasses.dataclass(frozen=True)
class Target:
    """What the search maximizes: a metric (one channel, or its largest channel), or the failure surrogate
    metric / threshold of a failure spec (threshold / metric for ``<``), > 1 where the spec fails."""

    text: str
    metric: str
    channel: int | None = None
    failure: FailureSpec | None = None

    @classmethod
    def of(cls, text: str, channels, failure_text: str) -> Target:
        metric, ch = parse_target("worst.metric", text, channels, failure_text)
        if metric == FAILURE_TARGET:
            spec = FailureSpec.parse(failure_text, channels=channels)
            return cls(text, spec.metric, spec.channel, spec)
        return cls(text, metric, ch)

    def value(self, metrics: dict):
        """The target of one sample's metrics (or of a batch: leading axes kept); jnp or NumPy arrays."""
        x = metrics[self.metric]
        if self.metric in PER_CHANNEL_METRICS:
            x = x[..., self.channel] if self.channel is not None else jnp.max(x, axis=-1)
        if self.failure is None:
            return x
        thr = self.failure.threshold
        return x / thr if self.failure.op in (">", ">=") else thr / x


def search_mode(mode: str, d: int) -> str:
    """``worst.mode`` with ``auto`` resolved: forward mode up to AUTO_FORWARD_MAX box coordinates (as tuning)."""
    if mode != "auto":
        return mode
    return "forward" if d <= AUTO_FORWARD_MAX else "reverse"


def start_points(d: int, section: WorstSection, seed: int) -> tuple[np.ndarray, list[str]]:
    """(starts (S, d) in [0, 1]^d, kind of each): corners (all of them if 2^d fit, else random ones),
    scrambled Sobol points, then uniform random points."""
    rng = np.random.default_rng(seed)
    S, nc, ns = section.starts, section.corner_starts, section.sobol_starts
    if 2**d <= nc:
        corners = np.array(list(itertools.product((0.0, 1.0), repeat=d)))
    else:
        corners = rng.integers(0, 2, (nc, d)).astype(np.float64)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # a Sobol sample that is not a power of 2 is still a fine spread
        sobol = qmc.Sobol(d, scramble=True, seed=seed).random(ns) if ns else np.zeros((0, d))
    rand = rng.uniform(size=(S - len(corners) - ns, d))
    kinds = ["corner"] * len(corners) + ["sobol"] * ns + ["random"] * len(rand)
    return np.concatenate([corners, sobol, rand]), kinds


def search_value(spec: RunSpec, box: UncertaintyBox, target: Target, section: WorstSection, mode: str = "reverse"):
    """``value(u (d,), gains) -> target`` of the search's closed loop (smoothed law, search horizon), to be
    differentiated in `mode` (the checkpointed adjoint, `worst.checkpoint_every`, is for reverse mode)."""
    system = spec.system(controller=gradient_law(spec.controller, section.switching), horizon=section.horizon,
                         transient=section.transient)  # fmt: skip
    base = spec.scenario()
    lo, span = jnp.asarray(box.lo), jnp.asarray(box.hi - box.lo)
    ck = section.checkpoint_every if mode == "reverse" else None

    def value(u, gains):
        draws = box.draws(lo + span * u)
        return target.value(rollout(system, scenario_from_draws(spec, draws, base), gains, checkpoint_every=ck).metrics)

    return value


class Ascent(NamedTuple):
    """The state of the multi-start ascent: current points u (S, d), Adam state, each start's best value
    (S,) and point (S, d)."""

    u: jnp.ndarray
    opt_state: tuple
    best_value: jnp.ndarray
    best_u: jnp.ndarray


def ascent_start(u0) -> Ascent:
    u0 = jnp.asarray(u0, jnp.float64)
    return Ascent(u0, optax.scale_by_adam().init(u0), jnp.full(u0.shape[:1], -jnp.inf), u0)


def ascent_function(value, steps_per_call: int, mode: str = "reverse"):
    """jitted ``(state, gains, lr (S, 1)) -> (state, history)``: `steps_per_call` projected Adam ascent steps
    from every start at once, start i with learning rate lr[i] (box units per step); the gradient in
    ``"forward"`` (``jax.jacfwd``: d tangents) or ``"reverse"`` mode. A step whose value or
    gradient is not finite is not taken (the start goes back to its best point). history: value,
    grad_norm (steps, S) and u (steps, S, d) where each step evaluated."""
    vg = jax.vmap(gradients.value_and_grad(value, mode), in_axes=(0, None))
    adam = optax.scale_by_adam()

    def run(state: Ascent, gains, lr):
        def step(c: Ascent, _):
            v, g = vg(c.u, gains)
            ok = jnp.isfinite(v) & jnp.all(jnp.isfinite(g), -1)
            better = ok & (v > c.best_value)
            best_v = jnp.where(better, v, c.best_value)
            best_u = jnp.where(better[:, None], c.u, c.best_u)
            g = jnp.where(ok[:, None], g, 0.0)
            upd, st = adam.update(g, c.opt_state, c.u)  # ascent: along +g
            nxt = jnp.clip(c.u + lr * upd, 0.0, 1.0)  # the projection onto the box
            nxt = jnp.where(ok[:, None], nxt, best_u)
            return Ascent(nxt, st, best_v, best_u), (v, jnp.linalg.norm(g, axis=-1), c.u)

        state, (hv, hg, hu) = jax.lax.scan(step, state, None, length=steps_per_call)
        return state, {"value": hv, "grad_norm": hg, "u": hu}

    return jax.jit(run)


def run_ascent(fn, state: Ascent, gains, lr, steps: int, steps_per_call: int, key, compiled=None):
    """`steps` ascent steps in calls of `steps_per_call`: (state, history on the host, compiled, compile s,
    run s); key: everything `fn` depends on, for the program cache (`mmjax.engine.programs`);
    `compiled` reuses a function compiled before (the same shapes)."""
    t_compile = 0.0
    if compiled is None:
        t = time.perf_counter()
        compiled = compile_cached(fn, (state, gains, lr), key, "worst-search")
        t_compile = time.perf_counter() - t
    t = time.perf_counter()
    hists = []
    for _ in range(steps // steps_per_call):
        state, h = compiled(state, gains, lr)
        hists.append(jax.device_get(h))
    state = jax.block_until_ready(state)
    hist = {k: np.concatenate([h[k] for h in hists]) for k in hists[0]} if hists else {}
    return jax.device_get(state), hist, compiled, t_compile, time.perf_counter() - t


def evaluate_points(spec: RunSpec, box: UncertaintyBox, points, variant: str | None = None, gains=None) -> dict:
    """Metrics {name: (P[, n])} of physical box points (P, d) with the configured law and horizon, through the
    batch runner in chunks of ``mc.chunk_size`` (one compilation per config, cached in this process)."""
    variant = variant or spec.observer.name
    gains = spec.params if gains is None else gains
    points = np.asarray(points, np.float64)
    layout = ChunkLayout(len(points), spec.config.mc.chunk_size, jax.local_device_count())
    key = ("box", variant, spec.config.json, spec.model, box.names)
    entry, _ = compile_chunk(key, lambda on_trace: point_program(spec, box, variant, on_trace),
                             (points[layout.call([0])], gains))  # fmt: skip
    rows = collect({variant: entry}, layout, lambda r: (points[r], gains))
    return group_of(rows, variant)


# ----------------------------------------------------------------------------- the phases


def ascent_program(spec: RunSpec, box: UncertaintyBox, target: Target, section: WorstSection) -> tuple:
    """(ascent, key, mode): the jitted ascent of the search of `section` (`ascent_function` of `search_value`),
    its key for the program cache (all that it closes over) and its gradient mode (`search_mode`)."""
    mode = search_mode(section.mode, box.d)
    spc = section.steps_per_call
    ascent = ascent_function(search_value(spec, box, target, section, mode), spc, mode)
    return ascent, (dataclasses.replace(spec, params={}), box, target, mode, spc), mode


def multistart_ascent(ascent, u0, gains, section: WorstSection, key) -> tuple[dict, object]:
    """The search: ``steps`` ascent steps from every start u0 (S, d) at ``learning_rate``: ({best_u (S, d),
    best_value (S,), hist_value, hist_grad_norm (steps, S), hist_u (steps, S, d), compile_seconds,
    run_seconds}, the compiled ascent, for `polish`)."""
    lr = jnp.full((len(u0), 1), section.learning_rate)
    st, hist, compiled, tc, tr = run_ascent(ascent, ascent_start(u0), gains, lr, section.steps,
                                            section.steps_per_call, key)  # fmt: skip
    return {"best_u": st.best_u, "best_value": st.best_value, "hist_value": hist["value"],
            "hist_grad_norm": hist["grad_norm"], "hist_u": hist["u"], "compile_seconds": tc,
            "run_seconds": tr}, compiled  # fmt: skip


def polish(ascent, search: dict, gains, section: WorstSection, key, compiled=None) -> dict:
    """The best point of `search` (`multistart_ascent`'s arrays), replicated on every start's slot, with
    learning rates from polish_learning_rate down to a tenth of it (`compiled`, the search's function:
    no second compilation): {u (d,), value, start, hist_value (polish_steps,), compile_seconds,
    run_seconds}."""
    S = len(search["best_u"])
    i = max(int(worst_index(search["best_value"])), 0)  # the first start when none is finite
    out = {"u": search["best_u"][i], "value": search["best_value"][i], "start": i, "hist_value": np.zeros(0),
           "compile_seconds": 0.0, "run_seconds": 0.0}  # fmt: skip
    if not section.polish_steps:
        return out
    lr = jnp.asarray(np.geomspace(1.0, 0.1, S)[:, None] * section.polish_learning_rate)
    st, hist, _, tc, tr = run_ascent(ascent, ascent_start(np.repeat(search["best_u"][i : i + 1], S, 0)), gains,
                                     lr, section.polish_steps, section.steps_per_call, key,
                                     compiled)  # fmt: skip
    j = max(int(worst_index(st.best_value)), 0)
    if st.best_value[j] > out["value"]:
        out.update(u=st.best_u[j], value=st.best_value[j])
    out.update(hist_value=np.max(hist["value"], 1), compile_seconds=tc, run_seconds=tr)
    return out


def worst_of(value: np.ndarray, tol: float) -> tuple[int, np.ndarray]:
    """(worst, converged (S,)) of the re-evaluated targets (S + 1,) of every start's best point and the
    polished one: the worst is the largest finite value (the polished point when none is finite); start i
    converged to it when its value is within `tol` (relative) of it."""
    finite = np.isfinite(value)
    best = int(worst_index(value)) if finite.any() else len(value) - 1
    if not finite[best]:
        return best, np.zeros(len(value) - 1, bool)
    return best, finite[:-1] & (value[:-1] >= value[best] * (1 - tol))


def baseline_values(spec: RunSpec, target: Target, variant: str, seconds: float) -> dict:
    """Monte Carlo chunk calls of the configured uncertainty (observer `variant`), run until they have taken
    `seconds` (at least one call; compilation excluded): {value (rows,): their targets, seconds}."""
    entry, _ = chunk_function(spec, variant)
    vals, t, k = [], 0.0, 0
    rows_per_call = mc_layout(spec).call_rows
    while t < seconds or k == 0:
        rows = np.arange(k * rows_per_call, (k + 1) * rows_per_call)
        t0 = time.perf_counter()
        m, _ = jax.block_until_ready(entry.fn(*mc_arguments(spec, rows)))
        t += time.perf_counter() - t0
        vals.append(np.asarray(target.value({kk: np.asarray(v) for kk, v in m.items()}), np.float64))
        k += 1
    return {"value": np.concatenate(vals), "seconds": t}
