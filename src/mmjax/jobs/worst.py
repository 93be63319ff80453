"""The worst-case job: the point of the uncertainty box that maximizes a metric of the nonlinear closed loop.

1. **Starts** (`start_points`): box corners, a scrambled Sobol sequence and uniform random points,
   in box coordinates u ∈ [0, 1]^d (`mmjax.engine.box.UncertaintyBox`).
2. **Search** (`ascent_function`): projected gradient ascent with optax Adam from every start at
   once (vmapped), through the differentiable rollout with the search's smoothing (``sign`` ->
   ``tanh`` as in tuning, `mmjax.core.law.gradient_law`), over the search horizon; after every step u is
   clipped back into [0, 1] (the search never leaves the box). Each start keeps its best point.
3. **Polish**: the best point, alone, with a smaller learning rate.
4. **Re-evaluation**: every start's best point and the polished one with the configured law and
   horizon through the batch runner (`mmjax.engine.box.point_function`); the worst of them is the
   worst case, and a start *converged* to it when its value is within ``converge_tol`` of it.
5. **Baseline**: Monte Carlo chunks of the configured uncertainty, run until they have taken the
   search's wall time (compilation excluded on both sides), and their worst sample.
6. **Replay**: the worst case with full trajectories.

Each phase goes to the journal ``worst.chunks/`` when done, so a killed run resumes at the phase
it was in; ``worst.h5`` is written atomically at the end (`mmjax.store.worst`).
"""

from __future__ import annotations

import dataclasses
import itertools
import logging
import time
import warnings
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
from scipy.stats import qmc

from mmjax.analysis.statistics import worst_index
from mmjax.config import to_json
from mmjax.config.tune import AUTO_FORWARD_MAX
from mmjax.config.worst import FAILURE_TARGET, WORST_SCHEMA, parse_target, resolved
from mmjax.core.law import gradient_law
from mmjax.core.rollout import rollout
from mmjax.domain.catalog import PER_CHANNEL_METRICS, ChannelInfo
from mmjax.domain.specs import FailureSpec
from mmjax.engine.box import UncertaintyBox, point_program, scenario_from_draws
from mmjax.engine.journal import ChunkJournal
from mmjax.engine.programs import compile_cached
from mmjax.engine.runner import ChunkLayout, collect, compile_chunk, group_of, mc_arguments, output_folder, run_folder
from mmjax.engine.spec import RunSpec
from mmjax.jobs.montecarlo import chunk_function, mc_layout
from mmjax.runtime import provenance
from mmjax.store.worst import write_worst_file

log = logging.getLogger("mmjax")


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


def start_points(d: int, section: dict, seed: int) -> tuple[np.ndarray, list[str]]:
    """(starts (S, d) in [0, 1]^d, kind of each): corners (all of them if 2^d fit, else random ones),
    scrambled Sobol points, then uniform random points."""
    rng = np.random.default_rng(seed)
    S, nc, ns = section["starts"], section["corner_starts"], section["sobol_starts"]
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


def search_value(spec: RunSpec, box: UncertaintyBox, target: Target, section: dict, mode: str = "reverse"):
    """``value(u (d,), gains) -> target`` of the search's closed loop (smoothed law, search horizon), to be
    differentiated in `mode` (the checkpointed adjoint, `worst.checkpoint_every`, is for reverse mode)."""
    system = spec.system(controller=gradient_law(spec.controller, section["switching"]), horizon=section["horizon"],
                         transient=section["transient"])  # fmt: skip
    base = spec.scenario()
    lo, span = jnp.asarray(box.lo), jnp.asarray(box.hi - box.lo)
    ck = section["checkpoint_every"] if mode == "reverse" else None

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
    if mode == "forward":

        def value_and_grad(u, gains):
            grad, v = jax.jacfwd(lambda x: (value(x, gains),) * 2, has_aux=True)(u)
            return v, grad

    else:
        value_and_grad = jax.value_and_grad(value)
    vg = jax.vmap(value_and_grad, in_axes=(0, None))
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
    layout = ChunkLayout(len(points), spec.config["mc"]["chunk_size"], jax.local_device_count())
    key = ("box", variant, to_json(spec.config), spec.model, box.names)
    entry, _ = compile_chunk(key, lambda on_trace: point_program(spec, box, variant, on_trace),
                             (points[layout.call([0])], gains))  # fmt: skip
    rows = collect({variant: entry}, layout, lambda r: (points[r], gains))
    return group_of(rows, variant)


@dataclasses.dataclass
class WorstRun:
    """What the worst-case job did: the results file and the seconds of each phase."""

    path: Path
    seconds: dict


def run_worst(spec: RunSpec, out_dir=None, progress: bool | None = None, overwrite: bool = False) -> WorstRun:
    """The ``worst`` job: search, polish, re-evaluation, baseline, replay -> ``worst.h5`` (see the module)."""
    section = resolved(spec.config.get("worst") or {}, WORST_SCHEMA, "worst", spec.config, spec.model)
    channels = ChannelInfo.of(spec.model)
    target = Target.of(section["metric"], channels.names, spec.config["mc"]["failure"])  # refused before compiling
    box = UncertaintyBox.of(spec)
    if box.d == 0:
        raise ValueError("worst: the [uncertainty] box is a point (no range to search); give uncertainty ranges")
    with run_folder(output_folder(spec, out_dir), "worst.h5", to_json(spec.config), overwrite) as out:
        return _worst(spec, section, target, box, channels, out, overwrite)


def _phase(journal: ChunkJournal, c: int, name: str, compute):
    """Phase c's arrays from the journal, or computed now and journaled."""
    if c in journal.done():
        log.info(f"worst: {name} already done (journal)")
        return journal.read(c)
    arrays = {k: np.asarray(v) for k, v in compute().items()}
    journal.write(c, arrays)
    return arrays


def _worst(spec, section, target, box, channels, out: Path, overwrite) -> WorstRun:
    cfg = spec.config
    journal = ChunkJournal(out / "worst.chunks", to_json(cfg), {"phases": 5}, overwrite)
    gains = spec.params
    u0, kinds = start_points(box.d, section, spec.seed)
    S, spc = len(u0), section["steps_per_call"]
    mode = search_mode(section["mode"], box.d)
    ascent = ascent_function(search_value(spec, box, target, section, mode), spc, mode)
    program = (dataclasses.replace(spec, params={}), box, target, mode, spc)  # all that `ascent` closes over
    variant = spec.observer.name
    compiled = None

    def search():
        nonlocal compiled
        log.info(f"worst {spec.name}: {S} starts x {section['steps']} steps over {box.d} coordinates "
                 f"({mode} mode) ...")  # fmt: skip
        lr = jnp.full((S, 1), section["learning_rate"])
        st, hist, compiled, tc, tr = run_ascent(ascent, ascent_start(u0), gains, lr, section["steps"], spc, program)
        log.info(f"worst {spec.name}: search compiled in {tc:.1f} s, ran in {tr:.1f} s")
        return {"best_u": st.best_u, "best_value": st.best_value, "hist_value": hist["value"],
                "hist_grad_norm": hist["grad_norm"], "hist_u": hist["u"], "compile_seconds": tc,
                "run_seconds": tr}  # fmt: skip

    s = _phase(journal, 0, "search", search)

    def polish():
        """The best point, replicated on every start's slot, with learning rates from polish_learning_rate
        down to a tenth of it (the same compiled function: no second compilation)."""
        i = max(int(worst_index(s["best_value"])), 0)  # the first start when none is finite
        out = {"u": s["best_u"][i], "value": s["best_value"][i], "start": i, "hist_value": np.zeros(0),
               "compile_seconds": 0.0, "run_seconds": 0.0}  # fmt: skip
        if not section["polish_steps"]:
            return out
        lr = jnp.asarray(np.geomspace(1.0, 0.1, S)[:, None] * section["polish_learning_rate"])
        st, hist, _, tc, tr = run_ascent(ascent, ascent_start(np.repeat(s["best_u"][i : i + 1], S, 0)), gains,
                                         lr, section["polish_steps"], spc, program, compiled)  # fmt: skip
        j = max(int(worst_index(st.best_value)), 0)
        if st.best_value[j] > out["value"]:
            out.update(u=st.best_u[j], value=st.best_value[j])
        out.update(hist_value=np.max(hist["value"], 1), compile_seconds=tc, run_seconds=tr)
        return out

    p = _phase(journal, 1, "polish", polish)
    candidates = np.concatenate([s["best_u"], p["u"][None]])  # (S + 1, d): every start's best, the polished one

    def reevaluate():
        return evaluate_points(spec, box, box.to_physical(candidates), variant)

    metrics = _phase(journal, 2, "re-evaluation", reevaluate)
    value = np.asarray(target.value(metrics), np.float64)
    finite = np.isfinite(value)
    best = int(worst_index(value)) if finite.any() else len(candidates) - 1
    t_search = float(s["run_seconds"] + p["run_seconds"])

    def baseline():
        if not section["baseline"]:
            return {"value": np.zeros(0), "seconds": 0.0}
        entry, _ = chunk_function(spec, variant)
        vals, t, k = [], 0.0, 0
        rows_per_call = mc_layout(spec).call_rows
        while t < t_search or k == 0:
            rows = np.arange(k * rows_per_call, (k + 1) * rows_per_call)
            t0 = time.perf_counter()
            m, _ = jax.block_until_ready(entry.fn(*mc_arguments(spec, rows)))
            t += time.perf_counter() - t0
            vals.append(np.asarray(target.value({kk: np.asarray(v) for kk, v in m.items()}), np.float64))
            k += 1
        return {"value": np.concatenate(vals), "seconds": t}

    b = _phase(journal, 3, "baseline", baseline)

    def replay():
        system = spec.system(variant=variant)
        x = jnp.asarray(box.to_physical(candidates[best]))
        run = jax.jit(lambda x, g: rollout(system, scenario_from_draws(spec, box.draws(x)), g,
                                           record_every=spec.record_every).trajectory)  # fmt: skip
        return jax.device_get(run(x, gains))

    traj = _phase(journal, 4, "replay", replay)
    tol = section["converge_tol"]
    converged = finite[:-1] & (value[:-1] >= value[best] * (1 - tol)) if finite[best] else np.zeros(len(u0), bool)
    seconds = {"search": float(s["run_seconds"]), "search_compile": float(s["compile_seconds"]),
               "polish": float(p["run_seconds"]), "polish_compile": float(p["compile_seconds"]),
               "baseline": float(b["seconds"])}  # fmt: skip
    path = write_worst_file(
        out / "worst.h5", cfg, provenance(spec.seed), channels, box, target.text, {**section, "mode": mode},
        starts=dict(u0=u0, kind=np.array(kinds, dtype="S"), u=s["best_u"], value_search=s["best_value"],
                    value=value[:-1], converged=converged),
        history=dict(value=s["hist_value"], grad_norm=s["hist_grad_norm"], u=s["hist_u"]),
        polish=dict(value=p["hist_value"], start=int(p["start"])),
        worst=dict(u=candidates[best], value=value[best], value_search=float(p["value"]) if best == len(u0)
                   else float(s["best_value"][best]), candidate=best,
                   metrics={k: v[best] for k, v in metrics.items()}),
        baseline=dict(value=b["value"]), trajectory=traj, seconds=seconds,
    )  # fmt: skip
    return WorstRun(path, seconds)
