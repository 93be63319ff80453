"""The worst-case search: the point of the uncertainty box that maximizes a metric of the nonlinear closed loop.

All points are in box coordinates u ∈ [0, 1]^d (`mmjax.engine.box.UncertaintyBox`); phases are periodic
(`UncertaintyBox.project`: they wrap where the other coordinates are clipped).

1. **Screen** (`screen_points`, `evaluate_points`): a scrambled Sobol design of ``worst.screen`` points
   (``auto``: 16·d rounded up to a power of 2, at most 1024; `mmjax.config.worst.screen_size`) with the
   configured law and horizon through the batch runner.
2. **Starts** (`start_points`): box corners (the non-periodic coordinates at their bounds), scrambled Sobol
   points, and for the rest of ``worst.starts`` the best screened points, at least a design spacing apart
   (`best_screened`; uniform random points without a screen). The best screened points not started yet,
   then random points, are the *restart pool* (`restart_pool`).
3. **Search** (`ascent_function`, `multistart_ascent`): ``worst.starts`` slots, vmapped, through the
   differentiable rollout with the search's smoothing (``sign`` -> ``tanh`` as in tuning,
   `mmjax.core.law.gradient_law`), over the search horizon. Each slot runs a monotone projected ascent
   with a step per coordinate (Rprop's, with a line search): a step that climbs is kept, and each
   coordinate's step grows ×1.2 where the gradient kept its sign and halves where it flipped; one that
   does not climb is tried again from the run's best point at half the steps. The first steps are
   ``learning_rate`` box widths. A run whose steps all fell below 1 % of that has converged, and its slot
   restarts from the next pool point. So no run ends below where it began, and the budget (``starts`` ×
   ``steps`` gradient rollouts) goes to runs that climb instead of circling a maximum or wandering off a
   narrow peak.
4. **Re-evaluation** (`evaluate_points`): every slot's best point with the configured law and horizon.
5. **Baseline** (`baseline_values`): Monte Carlo chunks of the configured uncertainty, run until they
   have taken the search's wall time (screen, ascent and the polish's estimate; compilation excluded on
   both sides).
6. **Polish** (`polish_starts`, `polish`): the same ascent (no second compilation), ``polish_steps`` steps
   at ``polish_learning_rate``, from the best points evaluated *anywhere* — screen, the slots' best points
   and the baseline's samples, a design spacing apart — then re-evaluated with the configured law.

The worst case is the worst of *every* point evaluated with the configured law — screen, starts'
best points, baseline samples, polished points (`mmjax.domain.choices.Origin`, `worst_of`) — so it is
never below its own baseline, and the polish ascends from the baseline's best when that is the best
found; a start *converged* when its re-evaluated best is within ``converge_tol`` of the worst case.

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
from scipy.stats import qmc

from mmjax.analysis.failure import failure_surrogate
from mmjax.analysis.statistics import worst_index
from mmjax.config.section_types import WorstSection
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


def start_points(
    box: UncertaintyBox, section: WorstSection, seed: int, screen_u=None, screen_value=None
) -> tuple[np.ndarray, list[str]]:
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
    system = spec.system(
        controller=gradient_law(spec.controller, section.switching),
        horizon=section.horizon,
        transient=section.transient,
        gradient=True,
    )
    base = spec.scenario()
    lo, span = jnp.asarray(box.lo), jnp.asarray(box.hi - box.lo)
    ck = section.checkpoint_every if mode == "reverse" else None

    def value(u, gains):
        draws = box.draws(lo + span * u)
        return target.value(rollout(system, scenario_from_draws(spec, draws, base), gains, checkpoint_every=ck).metrics)

    return value


class Ascent(NamedTuple):
    """The state of the multi-start ascent, per slot (S of them): the point to evaluate next u (S, d), the slot's
    best value (S,) and point (S, d) over all its runs, the current run's best value (S,), point (S, d), the
    gradient's signs there (S, d) and its per-coordinate steps (S, d) (box widths), the slot's restart count
    (S,) and the index of the next unused pool point (a scalar)."""

    u: jnp.ndarray
    best_value: jnp.ndarray
    best_u: jnp.ndarray
    run_value: jnp.ndarray
    run_u: jnp.ndarray
    run_sign: jnp.ndarray
    lr: jnp.ndarray
    restarts: jnp.ndarray
    next_pool: jnp.ndarray


# Rprop's factors (Riedmiller & Braun 1993): a coordinate's step after a climb whose gradient kept its sign / flipped
GROW, SHRINK = 1.2, 0.5
STEP_MAX = 0.5  # the largest step of a coordinate, box widths
FINAL_RATE = 0.01  # a run is spent once all its steps fell below this fraction of its first step


def ascent_start(u0, lr0) -> Ascent:
    """The state of runs from u0 (S, d) with first steps lr0 (S, 1) (box widths, every coordinate)."""
    u0 = jnp.asarray(u0, jnp.float64)
    S = u0.shape[0]
    minus = jnp.full((S,), -jnp.inf)
    lr = jnp.broadcast_to(jnp.asarray(lr0, jnp.float64), u0.shape)
    return Ascent(u0, minus, u0, minus, u0, jnp.zeros_like(u0), lr, jnp.zeros((S,), jnp.int32), jnp.int32(0))


def clip_to_box(u):
    """The projection of a box without periodic coordinates: u clipped into [0, 1]."""
    return jnp.clip(u, 0.0, 1.0)


def _where(mask, a, b):
    """Per slot: a where mask (S,), else b (leaves with a leading slot axis, any rank)."""
    return jax.tree.map(lambda x, y: jnp.where(mask.reshape(mask.shape + (1,) * (x.ndim - 1)), x, y), a, b)


def ascent_function(value, steps_per_call: int, mode: str = "reverse", project=clip_to_box):
    """jitted ``(state, gains, lr0 (S, 1), pool (P, d), n_pool) -> (state, history)``: `steps_per_call` steps of
    every slot at once, each a monotone projected ascent with a step per coordinate (`Ascent`; Rprop's steps
    with a line search on the value):

    - evaluate the value and gradient at u (``"forward"``: ``jax.jacfwd``, d tangents; or ``"reverse"`` mode);
    - if it is above the run's best (finite value and gradient), it is the run's new best and the direction
      is the gradient's signs there; a coordinate whose sign is the one at the previous best grows its step
      by GROW (at most STEP_MAX), one whose sign flipped (it passed a maximum along it) shrinks it by SHRINK;
      otherwise every step shrinks by SHRINK and the run tries again from its best point, a shorter way.
      So a coordinate along which the target rises steadily (a mass pressing to its bound) takes long steps
      while one with narrow ripples (a frequency) takes short ones;
    - the next point: `project` (best + steps · signs) (`mmjax.engine.box.UncertaintyBox.project`: phases
      wrap, the rest is clipped);
    - a run whose steps all fell below FINAL_RATE·lr0 has converged (or found nothing above its best): the
      slot restarts from the next unused point of `pool` (the first `n_pool` rows: e.g. the best screened
      points not started yet), so the budget goes where ascents climb; without one left it goes on
      refining its best point.

    Every evaluation is either a new best of its run or a shorter try from it, so a run never ends below
    where it started. history: value, grad_norm, lr (the largest step), restart (steps, S) bool and u
    (steps, S, d) where each step evaluated."""
    vg = jax.vmap(gradients.value_and_grad(value, mode), in_axes=(0, None))

    def run(state: Ascent, gains, lr0, pool, n_pool):
        def step(c: Ascent, _):
            v, g = vg(c.u, gains)
            ok = jnp.isfinite(v) & jnp.all(jnp.isfinite(g), -1)
            climbed = ok & (v > c.run_value)
            g = jnp.where(ok[:, None], g, 0.0)
            sign = jnp.sign(g)
            same = sign * c.run_sign
            grown = jnp.where(same > 0, jnp.minimum(c.lr * GROW, STEP_MAX), jnp.where(same < 0, c.lr * SHRINK, c.lr))
            lr = jnp.where(climbed[:, None], grown, c.lr * SHRINK)
            run_sign = jnp.where(climbed[:, None], sign, c.run_sign)
            run_u = jnp.where(climbed[:, None], c.u, c.run_u)
            run_value = jnp.where(climbed, v, c.run_value)
            better = ok & (v > c.best_value)
            best_value = jnp.where(better, v, c.best_value)
            best_u = jnp.where(better[:, None], c.u, c.best_u)
            nxt = project(run_u + lr * run_sign)
            # spent runs take the next pool points, in slot order
            spent = jnp.max(lr, -1) < FINAL_RATE * lr0[:, 0]
            k = c.next_pool + jnp.cumsum(spent) - 1
            take = spent & (k < n_pool)
            fresh = pool[jnp.clip(k, 0, pool.shape[0] - 1)]
            restart = ascent_start(fresh, lr0)
            nxt = jnp.where(take[:, None], fresh, nxt)
            out = Ascent(
                nxt,
                best_value,
                best_u,
                run_value,
                run_u,
                run_sign,
                lr,
                c.restarts + take,
                c.next_pool + jnp.sum(take).astype(jnp.int32),
            )
            keep = ("u", "best_value", "best_u", "restarts", "next_pool")  # the slot's, not the run's
            out = out._replace(
                **{f: _where(take, getattr(restart, f), getattr(out, f)) for f in Ascent._fields if f not in keep}
            )
            return out, (v, jnp.linalg.norm(g, axis=-1), jnp.max(c.lr, -1), take, c.u)

        state, (hv, hg, hl, hr, hu) = jax.lax.scan(step, state, None, length=steps_per_call)
        return state, {"value": hv, "grad_norm": hg, "lr": hl, "restart": hr, "u": hu}

    return jax.jit(run)


def run_ascent(
    fn, state: Ascent, gains, lr0, pool, steps: int, steps_per_call: int, key, compiled=None, pool_rows: int = 1
):
    """`steps` ascent steps in calls of `steps_per_call` of slots of first steps lr0 (S, 1), restarting from the
    rows of `pool` (≤ pool_rows, d) (`ascent_function`; padded to pool_rows rows that are never taken, so that
    the search and the polish have one shape): (state, history on the host, compiled, compile s, run s); key:
    everything `fn` depends on, for the program cache (`mmjax.engine.programs`); `compiled` reuses a function
    compiled before (the same shapes)."""
    lr0 = jnp.asarray(lr0, jnp.float64)
    pool = np.asarray(pool, np.float64).reshape(-1, state.u.shape[1])
    n_pool = jnp.int32(len(pool))
    pool = jnp.asarray(
        np.concatenate([pool, np.zeros((max(pool_rows, 1) - len(pool), pool.shape[1]))])
        if len(pool) < max(pool_rows, 1)
        else pool
    )
    t_compile = 0.0
    if compiled is None:
        t = time.perf_counter()
        compiled = compile_cached(fn, (state, gains, lr0, pool, n_pool), key, "worst-search")
        t_compile = time.perf_counter() - t
    t = time.perf_counter()
    hists = []
    for _ in range(steps // steps_per_call):
        state, h = compiled(state, gains, lr0, pool, n_pool)
        hists.append(jax.device_get(h))
    state = jax.block_until_ready(state)
    hist = {k: np.concatenate([h[k] for h in hists]) for k in hists[0]} if hists else {}
    return jax.device_get(state), hist, compiled, t_compile, time.perf_counter() - t


def evaluate_points(
    spec: RunSpec, box: UncertaintyBox, points, variant: str | None = None, gains=None, seconds: dict | None = None
) -> dict:
    """Metrics {name: (P[, n])} of physical box points (P, d) with the configured law and horizon, through the
    batch runner in chunks of ``mc.chunk_size`` (one compilation per config, cached in this process);
    `seconds` (a dict), if given, gets the compile_seconds (0 when cached) and run_seconds it took."""
    variant = variant or spec.observer.name
    gains = spec.params if gains is None else gains
    points = np.asarray(points, np.float64)
    layout = ChunkLayout(len(points), spec.config.mc.chunk_size, jax.local_device_count())
    key = ("box", variant, spec.config.json, spec.model, box.names)
    t = time.perf_counter()
    entry, built = compile_chunk(
        key, lambda on_trace: point_program(spec, box, variant, on_trace), (points[layout.call([0])], gains)
    )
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


def pool_size(section: WorstSection, d: int) -> int:
    """The rows of the restart pool (`restart_pool`, `polish_pool`): the screen's size (at least 1), so that
    the search and the polish call one compiled ascent."""
    return max(screen_size(section.screen, d), 1)


def restart_pool(box: UncertaintyBox, section: WorstSection, seed: int, screen_u, screen_value, started) -> np.ndarray:
    """Where spent runs restart (`ascent_function`): the best screened points (`best_screened`: a design spacing
    apart, by decreasing value) not among the starts `started` (R, d), then uniform random points (a stream of
    their own) up to `pool_size` rows."""
    P = pool_size(section, box.d)
    u = np.asarray(screen_u, np.float64).reshape(-1, box.d)
    if len(u):
        order = best_screened(box, u, np.asarray(screen_value), len(u))
        used = np.zeros(len(u), bool)
        for x in np.asarray(started, np.float64).reshape(-1, box.d):
            used |= np.all(u == x, -1)
        u = u[order][~used[order]]
    rand = np.random.default_rng([seed, 2]).uniform(size=(max(P - len(u), 0), box.d))
    return np.concatenate([u, rand])[:P]


def multistart_ascent(ascent, u0, pool, gains, section: WorstSection, key) -> tuple[dict, object]:
    """The search: ``steps`` steps of every slot from u0 (S, d) at first steps ``learning_rate``, spent runs
    restarting from `pool` (`restart_pool`): ({best_u (S, d), best_value (S,), restarts (S,), hist_value,
    hist_grad_norm, hist_lr, hist_restart (steps, S), hist_u (steps, S, d), compile_seconds, run_seconds},
    the compiled ascent, for `polish`)."""
    lr0 = jnp.full((len(u0), 1), section.learning_rate)
    rows = pool_size(section, len(u0[0]))
    st, hist, compiled, tc, tr = run_ascent(
        ascent, ascent_start(u0, lr0), gains, lr0, pool, section.steps, section.steps_per_call, key, pool_rows=rows
    )
    arrays = {
        "best_u": st.best_u,
        "best_value": st.best_value,
        "restarts": st.restarts,
        **{f"hist_{k}": v for k, v in hist.items()},
        "compile_seconds": tc,
        "run_seconds": tr,
    }
    return arrays, compiled


def polish_starts(box: UncertaintyBox, u, value, S: int, P: int) -> tuple[np.ndarray, np.ndarray]:
    """(starts (S, d), pool (≤ P, d)) of the polish: the best points evaluated anywhere (u (N, d), value (N,),
    configured law: screen, the slots' best points, the baseline), a design spacing apart (`best_screened`);
    the first S start the slots, the next P are their restart pool."""
    order = best_screened(box, np.asarray(u, np.float64), np.asarray(value), min(S + P, len(u)))
    return np.asarray(u)[order[:S]], np.asarray(u)[order[S : S + P]]


def polish(ascent, starts, pool, gains, section: WorstSection, key, compiled=None) -> dict:
    """``polish_steps`` steps of the search's ascent (`compiled`: no second compilation) from `starts` (S, d)
    (`polish_starts`: the best points found anywhere) at first steps ``polish_learning_rate``, spent runs
    restarting from `pool`: {u (S, d), value_search (S,): each slot's best point and value (smoothed law),
    hist_value (polish_steps,): the best value of each step over the slots, compile_seconds, run_seconds}."""
    S = len(starts)
    out = {
        "u": np.asarray(starts, np.float64),
        "value_search": np.full(S, -np.inf),
        "hist_value": np.zeros(0),
        "compile_seconds": 0.0,
        "run_seconds": 0.0,
    }
    if not section.polish_steps:
        return out
    lr0 = jnp.full((S, 1), section.polish_learning_rate)
    rows = pool_size(section, starts.shape[1])
    st, hist, _, tc, tr = run_ascent(
        ascent,
        ascent_start(starts, lr0),
        gains,
        lr0,
        pool,
        section.polish_steps,
        section.steps_per_call,
        key,
        compiled,
        rows,
    )
    finite = np.where(np.isfinite(hist["value"]), hist["value"], -np.inf)
    out.update(
        u=np.asarray(st.best_u),
        value_search=np.asarray(st.best_value),
        hist_value=np.max(finite, 1),
        compile_seconds=tc,
        run_seconds=tr,
    )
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


def baseline_values(
    spec: RunSpec, target: Target, variant: str, seconds: float, box: UncertaintyBox | None = None
) -> dict:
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
