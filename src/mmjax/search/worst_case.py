"""The worst-case search: the point of the uncertainty box that maximizes a metric of the nonlinear closed loop.

All points are in box coordinates u ∈ [0, 1]^d (`mmjax.engine.box.UncertaintyBox`); phases are periodic
(`UncertaintyBox.project`: they wrap where the other coordinates are clipped).

1. **Screen** (`screen_points`, `evaluate_points`): a scrambled Sobol design of ``worst.screen`` points
   (``auto``: 16·d rounded up to a power of 2, at most 1024; `mmjax.config.worst.screen_size`) with the
   configured law and horizon through the batch runner.
2. **Starts** (`start_points`): box corners (the non-periodic coordinates at their bounds), scrambled Sobol
   points, and for the rest of ``worst.starts`` the best screened points, at least a design spacing apart
   (`best_screened`; uniform random points without a screen).
3. **Search** (`ascent_function`, `multistart_ascent`): projected gradient ascent with optax Adam from
   every start at once (vmapped), through the differentiable rollout with the search's smoothing
   (``sign`` -> ``tanh`` as in tuning, `mmjax.core.law.gradient_law`), over the search horizon; after
   every step u is projected back into the box (the search never leaves it). The learning rate decays
   along a cosine to 1 % of its first value (optax's ``cosine_decay_schedule``, `learning_rates`), so an
   ascent that circles a maximum settles on it by the last steps. Each start keeps its best point.
4. **Polish** (`polish`): the best point, alone, with a smaller learning rate.
5. **Re-evaluation** (`evaluate_points`): every start's best point and the polished one with the configured
   law and horizon.
6. **Baseline** (`baseline_values`): Monte Carlo chunks of the configured uncertainty, run until they
   have taken the search's wall time (screen, ascent and polish; compilation excluded on both sides).

The worst case is the worst of *every* point evaluated with the configured law — screen, starts'
best points, polish, baseline samples (`mmjax.domain.choices.Origin`, `worst_of`) — so it is never below its own
baseline; a start *converged* when its re-evaluated best is within ``converge_tol`` of the worst case.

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

from mmjax.analysis.failure import failure_surrogate
from mmjax.analysis.statistics import worst_index
from mmjax.config.sections import WorstSection
from mmjax.config.tune import AUTO_FORWARD_MAX
from mmjax.config.worst import FAILURE_TARGET, parse_target, screen_size
from mmjax.core.law import gradient_law
from mmjax.core.rollout import rollout
from mmjax.domain.catalog import PER_CHANNEL_METRICS
from mmjax.domain.specs import Failure, FailureSpec, parse_failure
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
    of ``mc.failure`` (`mmjax.analysis.failure.failure_surrogate`), > 1 exactly where the spec fails: per
    comparison a signed margin scaled by the threshold (`mmjax.analysis.failure.margin`), the max over an ``or``,
    the min over an ``and`` (exact, not smoothed: the ascent follows the branch that decides the spec).

    failure: the resolved `mmjax.domain.specs.Failure` (a `FailureSpec` or a compound `FailureExpr`);
    metric / channel: its comparison's for a single comparison, "failure" / None for a compound spec."""

    text: str
    metric: str
    channel: int | None = None
    failure: Failure | None = None

    @classmethod
    def of(cls, text: str, channels, failure_text: str) -> Target:
        metric, ch = parse_target("worst.metric", text, channels, failure_text)
        if metric == FAILURE_TARGET:
            spec = parse_failure(failure_text, channels=channels)
            if isinstance(spec, FailureSpec):
                return cls(text, spec.metric, spec.channel, spec)
            return cls(text, FAILURE_TARGET, None, spec)
        return cls(text, metric, ch)

    def value(self, metrics: dict):
        """The target of one sample's metrics (or of a batch: leading axes kept); jnp or NumPy arrays."""
        if self.failure is not None:
            return failure_surrogate(self.failure, metrics, jnp)
        x = metrics[self.metric]
        if self.metric in PER_CHANNEL_METRICS:
            x = x[..., self.channel] if self.channel is not None else jnp.max(x, axis=-1)
        return x


def search_mode(mode: str, d: int) -> str:
    """``worst.mode`` with ``auto`` resolved: forward mode up to AUTO_FORWARD_MAX box coordinates (as tuning)."""
    if mode != "auto":
        return mode
    return "forward" if d <= AUTO_FORWARD_MAX else "reverse"


START_KINDS = ("corner", "sobol", "screen", "random")  # how a start was picked (`start_points`); the
# origin of its ascent's best point is "ascent:<kind>" (`mmjax.domain.choices.Origin`)


def screen_points(d: int, n: int, seed: int) -> np.ndarray:
    """The screening design: n scrambled Sobol points (n, d) in [0, 1)^d (scipy's `qmc.Sobol`; a stream
    of its own, not the Sobol starts')."""
    if not n:
        return np.zeros((0, d))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # a Sobol sample that is not a power of 2 is still a fine spread
        return qmc.Sobol(d, scramble=True, seed=np.random.default_rng([seed, 1])).random(n)


def best_screened(box: UncertaintyBox, u: np.ndarray, value: np.ndarray, k: int) -> np.ndarray:
    """Indices of k screened points u (P, d) by decreasing value (P,), each at least the design's spacing
    P^(-1/d) from those taken before (`UncertaintyBox.distance`: phases the short way round), so that
    the starts fall in different basins; the best of the rest fill up if too few are that far apart.
    Non-finite values come last."""
    order = np.argsort(-np.where(np.isfinite(value), value, -np.inf), kind="stable")
    if k <= 0 or not len(order):
        return order[:0]
    spacing = len(u) ** (-1.0 / u.shape[1])
    taken: list[int] = []
    for i in order:
        if len(taken) == k:
            break
        if not taken or np.min(box.distance(u[taken], u[i])) >= spacing:
            taken.append(int(i))
    rest = [int(i) for i in order if i not in set(taken)]
    return np.array(taken + rest[: k - len(taken)], int)


def start_points(box: UncertaintyBox, section: WorstSection, seed: int, screen_u=None,
                 screen_value=None) -> tuple[np.ndarray, list[str]]:  # fmt: skip
    """(starts (S, d) in [0, 1]^d, kind of each, `START_KINDS`): corners of the non-periodic coordinates (all
    of them if they fit in ``corner_starts``, else random ones; periodic coordinates, which have no corner,
    uniform), scrambled Sobol points, then for the rest of ``starts`` the best screened points
    (`best_screened` of `screen_u` (P, d), `screen_value` (P,)) and uniform random points for what the
    screen does not fill."""
    rng = np.random.default_rng(seed)
    d, periodic = box.d, np.asarray(box.periodic, bool)
    S, nc, ns = section.starts, section.corner_starts, section.sobol_starts
    d_edge = int(np.sum(~periodic))
    if not d_edge:
        corners = np.zeros((0, d))
    elif 2**d_edge <= nc:
        corners = np.zeros((2**d_edge, d))
        corners[:, ~periodic] = np.array(list(itertools.product((0.0, 1.0), repeat=d_edge)))
    else:
        corners = rng.integers(0, 2, (nc, d)).astype(np.float64)
    corners[:, periodic] = rng.uniform(size=(len(corners), int(periodic.sum())))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # a Sobol sample that is not a power of 2 is still a fine spread
        sobol = qmc.Sobol(d, scramble=True, seed=seed).random(ns) if ns else np.zeros((0, d))
    n_rest = S - len(corners) - ns
    if screen_u is not None and len(screen_u):
        screened = np.asarray(screen_u, np.float64)[best_screened(box, screen_u, np.asarray(screen_value), n_rest)]
    else:
        screened = np.zeros((0, d))
    rand = rng.uniform(size=(n_rest - len(screened), d))
    kinds = ["corner"] * len(corners) + ["sobol"] * ns + ["screen"] * len(screened) + ["random"] * len(rand)
    return np.concatenate([corners, sobol, screened, rand]), kinds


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
    """The state of the multi-start ascent: current points u (S, d), the optimizer state of every start
    (`ascent_optimizer`, vmapped), each start's best value (S,) and point (S, d)."""

    u: jnp.ndarray
    opt_state: tuple
    best_value: jnp.ndarray
    best_u: jnp.ndarray


def ascent_optimizer() -> optax.GradientTransformationExtraArgs:
    """One start's optimizer: Adam's direction (``update(g, state, u, value=-v)``; the value is for step-size
    rules that read it, none now); the learning rate multiplies its updates outside (`ascent_function`,
    `learning_rates`: a cosine decay)."""
    return optax.chain(optax.scale_by_adam())


def ascent_start(u0) -> Ascent:
    u0 = jnp.asarray(u0, jnp.float64)
    return Ascent(u0, jax.vmap(ascent_optimizer().init)(u0), jnp.full(u0.shape[:1], -jnp.inf), u0)


def clip_to_box(u):
    """The projection of a box without periodic coordinates: u clipped into [0, 1]."""
    return jnp.clip(u, 0.0, 1.0)


def ascent_function(value, steps_per_call: int, mode: str = "reverse", project=clip_to_box):
    """jitted ``(state, gains, lr (steps_per_call, S, 1)) -> (state, history)``: `steps_per_call` projected Adam
    ascent steps from every start at once, step k of start i with learning rate lr[k, i] (box units per step;
    `learning_rates`) (`ascent_optimizer`); the gradient in ``"forward"`` (``jax.jacfwd``: d tangents) or ``"reverse"``
    mode; `project` takes every new point back into the box (`mmjax.engine.box.UncertaintyBox.project`:
    phases wrap). A step whose value or gradient is not finite is not taken (the start goes back to its
    best point). history: value, grad_norm (steps, S) and u (steps, S, d) where each step evaluated."""
    vg = jax.vmap(gradients.value_and_grad(value, mode), in_axes=(0, None))
    update = jax.vmap(ascent_optimizer().update)

    def run(state: Ascent, gains, lr):
        def step(c: Ascent, lr):
            v, g = vg(c.u, gains)
            ok = jnp.isfinite(v) & jnp.all(jnp.isfinite(g), -1)
            better = ok & (v > c.best_value)
            best_v = jnp.where(better, v, c.best_value)
            best_u = jnp.where(better[:, None], c.u, c.best_u)
            g = jnp.where(ok[:, None], g, 0.0)
            # ascent: along +g
            upd, st = update(g, c.opt_state, c.u, value=jnp.where(ok, -v, jnp.inf))
            nxt = project(c.u + lr * upd)
            nxt = jnp.where(ok[:, None], nxt, best_u)
            return Ascent(nxt, st, best_v, best_u), (v, jnp.linalg.norm(g, axis=-1), c.u)

        state, (hv, hg, hu) = jax.lax.scan(step, state, lr, length=steps_per_call)
        return state, {"value": hv, "grad_norm": hg, "u": hu}

    return jax.jit(run)


FINAL_RATE = 0.01  # the cosine schedule's last learning rate, a fraction of the first


def learning_rates(lr, steps: int) -> np.ndarray:
    """The learning rate of every step (steps, S, 1) for starts of rates lr (S, 1): each decays from lr to
    FINAL_RATE·lr along a cosine over the `steps` (optax's ``cosine_decay_schedule``), so that an ascent's
    steps shrink to a small fraction of the box by its end whatever its gradients."""
    decay = optax.cosine_decay_schedule(1.0, max(steps - 1, 1), alpha=FINAL_RATE)
    return np.asarray(decay(np.arange(steps)), np.float64)[:, None, None] * np.asarray(lr, np.float64)[None]


def run_ascent(fn, state: Ascent, gains, lr, steps: int, steps_per_call: int, key, compiled=None):
    """`steps` ascent steps in calls of `steps_per_call`, start i at learning rates `learning_rates` of
    lr[i] (lr (S, 1)): (state, history on the host, compiled, compile s, run s); key: everything `fn`
    depends on, for the program cache (`mmjax.engine.programs`); `compiled` reuses a function compiled
    before (the same shapes)."""
    rates = jnp.asarray(learning_rates(lr, steps))
    t_compile = 0.0
    if compiled is None:
        t = time.perf_counter()
        compiled = compile_cached(fn, (state, gains, rates[:steps_per_call]), key, "worst-search")
        t_compile = time.perf_counter() - t
    t = time.perf_counter()
    hists = []
    for k in range(steps // steps_per_call):
        state, h = compiled(state, gains, rates[k * steps_per_call : (k + 1) * steps_per_call])
        hists.append(jax.device_get(h))
    state = jax.block_until_ready(state)
    hist = {k: np.concatenate([h[k] for h in hists]) for k in hists[0]} if hists else {}
    return jax.device_get(state), hist, compiled, t_compile, time.perf_counter() - t


def evaluate_points(spec: RunSpec, box: UncertaintyBox, points, variant: str | None = None, gains=None,
                    seconds: dict | None = None) -> dict:  # fmt: skip
    """Metrics {name: (P[, n])} of physical box points (P, d) with the configured law and horizon, through the
    batch runner in chunks of ``mc.chunk_size`` (one compilation per config, cached in this process);
    `seconds` (a dict), if given, gets the compile_seconds (0 when cached) and run_seconds it took."""
    variant = variant or spec.observer.name
    gains = spec.params if gains is None else gains
    points = np.asarray(points, np.float64)
    layout = ChunkLayout(len(points), spec.config.mc.chunk_size, jax.local_device_count())
    key = ("box", variant, spec.config.json, spec.model, box.names)
    t = time.perf_counter()
    entry, built = compile_chunk(key, lambda on_trace: point_program(spec, box, variant, on_trace),
                                 (points[layout.call([0])], gains))  # fmt: skip
    t_compile = time.perf_counter() - t
    rows = collect({variant: entry}, layout, lambda r: (points[r], gains))
    if seconds is not None:
        seconds.update(compile_seconds=t_compile if built else 0.0, run_seconds=time.perf_counter() - t - t_compile)
    return group_of(rows, variant)


def screen(spec: RunSpec, box: UncertaintyBox, target: Target, section: WorstSection, seed: int) -> dict:
    """The screening phase: `screen_points` of ``worst.screen`` points (`mmjax.config.worst.screen_size`)
    evaluated with the configured law: {u (P, d), value (P,), metrics {name: (P[, n])}, compile_seconds,
    run_seconds}."""
    u = screen_points(box.d, screen_size(section.screen, box.d), seed)
    seconds: dict = {"compile_seconds": 0.0, "run_seconds": 0.0}
    metrics = evaluate_points(spec, box, box.to_physical(u), seconds=seconds) if len(u) else {}
    value = np.asarray(target.value(metrics), np.float64) if len(u) else np.zeros(0)
    return {"u": u, "value": value, "metrics": metrics, **seconds}


# ----------------------------------------------------------------------------- the phases


def ascent_program(spec: RunSpec, box: UncertaintyBox, target: Target, section: WorstSection) -> tuple:
    """(ascent, key, mode): the jitted ascent of the search of `section` (`ascent_function` of `search_value`),
    its key for the program cache (all that it closes over) and its gradient mode (`search_mode`)."""
    mode = search_mode(section.mode, box.d)
    spc = section.steps_per_call
    project = box.project if np.any(box.periodic) else clip_to_box
    ascent = ascent_function(search_value(spec, box, target, section, mode), spc, mode, project)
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


def worst_of(value: np.ndarray, fallback: int = -1) -> int:
    """The index of the worst case among targets (N,) of points evaluated with the configured law: the
    largest finite value (`fallback` when none is finite)."""
    return int(worst_index(value)) if np.isfinite(value).any() else fallback


def converged(value: np.ndarray, worst: float, tol: float) -> np.ndarray:
    """Which starts (re-evaluated best targets (S,)) converged to the worst case `worst`: within `tol`
    (relative to |worst|) of it."""
    if not np.isfinite(worst):
        return np.zeros(len(value), bool)
    return np.isfinite(value) & (value >= worst - tol * abs(worst))


def baseline_values(spec: RunSpec, target: Target, variant: str, seconds: float,
                    box: UncertaintyBox | None = None) -> dict:  # fmt: skip
    """Monte Carlo chunk calls of the configured uncertainty (observer `variant`), run until they have taken
    `seconds` (at least one call; compilation excluded): {value (rows,): their targets, seconds} and, with
    `box`, u (rows, d): each sample's draws in box coordinates, and metrics {name: ([n])}: the metrics of
    the sample of the largest finite target."""
    entry, _ = chunk_function(spec, variant)
    vals, us, t, k = [], [], 0.0, 0
    best, best_metrics = -np.inf, {}
    rows_per_call = mc_layout(spec).call_rows
    while t < seconds or k == 0:
        rows = np.arange(k * rows_per_call, (k + 1) * rows_per_call)
        t0 = time.perf_counter()
        m, draws = jax.block_until_ready(entry.fn(*mc_arguments(spec, rows)))
        t += time.perf_counter() - t0
        m = {kk: np.asarray(v) for kk, v in m.items()}
        v = np.asarray(target.value(m), np.float64)
        vals.append(v)
        if box is not None:
            flat = {kk: np.asarray(x).reshape(len(rows), -1) for kk, x in draws.items()}
            us.append(box.to_unit(np.stack([flat[kk][:, j] for kk, j in box.slots], -1)))
            i = worst_of(v)
            if i >= 0 and v[i] > best:
                best, best_metrics = v[i], {kk: x[i] for kk, x in m.items()}
        k += 1
    out = {"value": np.concatenate(vals), "seconds": t}
    if box is not None:
        out.update(u=np.concatenate(us), metrics=best_metrics)
    return out
