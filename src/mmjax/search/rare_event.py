"""Rare failure probabilities: subset simulation and cross-entropy importance sampling in standard normal space.

**The space.** Every box coordinate (`mmjax.engine.box.UncertaintyBox`) gets a standard normal z_i; the
inputs are x_i = F_i⁻¹(Φ(z_i)) through the marginal a Monte Carlo sample draws it from (`normal_map`):
uniform over the box range for payload, friction, offsets, disturbances, delays (rounded to whole
periods as the sampler's), biases and uniform parameters; the truncated normal, lognormal, beta,
triangular and data parameters through their own quantile (`mmjax.engine.dependence.param_of_score`,
the copula's map); the inputs of ``[uncertainty.correlation]`` take the copula's scores L·z (L: the
Cholesky factor of its matrix). z ~ N(0, I) so gives exactly the distribution a Monte Carlo run draws
(sensor noise drawn per sample from a key excepted: `mmjax.config.rare.check_rare_inputs` refuses it).

**The limit state** (`LimitState`): a batch of points z (N, d) -> (y (N,), fail (N,)): y the failure surrogate
of ``mc.failure`` (`mmjax.analysis.failure.failure_surrogate`, > 1 where the spec fails; +inf for a sample
that failed with non-finite metrics, diverged or non-finite), fail the failure mask itself
(`failure_mask`), so the estimate is of exactly the failures a Monte Carlo run counts. The intermediate
levels are thresholds b < 1 on y; the last level counts `fail`.

**Subset simulation** (`subset_simulation`; Au & Beck 2001): N samples of z ~ N(0, I); each level's
threshold b_j is the (1 − p0) quantile of y (midway between the N·p0-th and the next largest), until
at least N·p0 samples fail. The N·p0 samples above b_j seed as many Markov chains of N / (N·p0) states
each, all advanced at once (one batched rollout per step), by adaptive conditional sampling
(Papaioannou et al. 2015): z' ~ N(ρ∘z, diag(σ²)), ρ = √(1 − σ²), σ_i = min(λ·σ̂_i, 1) (σ̂: the seeds'
std per coordinate), accepted iff y(z') > b_j (the proposal keeps N(0, I) invariant, so no Metropolis
ratio); λ is adapted after every step toward the acceptance `target_acceptance` (log λ += (â − a*)/√k).
P = ∏ p_j · P_F. Coefficient of variation: δ² = Σ_j δ_j² (levels taken as uncorrelated, Au & Beck eq. 18–20),
δ_0² = (1 − p_0)/(N p_0) for the independent first level, δ_j² = (1 − p_j)/(N p_j)·(1 + γ_j) with the
chains' correlation factor γ_j = 2 Σ_τ (1 − τ/Ns)·ρ_j(τ) from the indicator's autocovariance along the
chains (`chain_gamma`).

**Importance sampling** (`cross_entropy`, `importance_estimate`): a Gaussian q = N(μ, diag(s²)) fitted
by multi-level cross-entropy (Rubinstein; ρ = ``ce_rho``): from μ_0 (the origin, or the most probable
failure sample of subset simulation: the design point), each iteration samples q, takes the level
min(the (1 − ρ) quantile of y, the failure), and refits μ (and s with ``ce_std``) to the elites
weighted by φ(z)/q(z); it stops at the iteration whose elites are failures. The final estimate
P = mean(1_F·φ/q) over ``final_samples`` fresh samples of q, CoV = std(1_F·φ/q) / (√M·P).

**Interval** (`lognormal_interval`): P·exp(± z_{(1+c)/2}·√ln(1 + δ²)) — a lognormal with the estimate's
median and CoV, positive and skewed as these estimators' spread is; ``confidence`` c.

Every random number is drawn from `numpy.random.default_rng((seed, method, level))` (`level_rng`): a
level, an iteration, the final sample are each a function of the seed and the previous journaled level
alone, so a resumed run equals an uninterrupted one. Each level (iteration) is one call of `phase`
(identity by default; the job journals it, `mmjax.jobs.rare`).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
from scipy import special, stats

from mmjax.analysis.failure import failure_mask, failure_surrogate
from mmjax.config.dependence import copula_matrix
from mmjax.config.rare import check_rare_inputs
from mmjax.domain.specs import parse_failure
from mmjax.engine.batch import collect, group_of
from mmjax.engine.box import UncertaintyBox, point_program
from mmjax.engine.chunks import ChunkLayout
from mmjax.engine.compiled import compile_chunk
from mmjax.engine.dependence import param_of_score
from mmjax.engine.spec import RunSpec

SUBSET, IMPORTANCE = 0, 1  # the method's stream of random numbers (`level_rng`)
FINAL_LEVEL = 1 << 20  # the level of importance sampling's final sample (`level_rng`)


def level_rng(seed: int, method: int, level: int) -> np.random.Generator:
    """The generator of one level (subset simulation) or iteration (cross-entropy): keyed by all three."""
    return np.random.default_rng([int(seed), int(method), int(level)])


def run_now(c: int, name: str, compute: Callable[[], dict]) -> dict:
    """The default `phase`: compute it (the job journals it instead, `mmjax.jobs.rare`)."""
    return compute()


# ----------------------------------------------------------------------------- the space and the limit state


@dataclasses.dataclass(frozen=True, eq=False)
class NormalMap:
    """z (N, d) standard normal -> physical box values x (N, d) of the box's coordinates, through each
    input's own marginal (see the module). kinds: per coordinate, "uniform" or the parameter's dist."""

    box: UncertaintyBox
    kinds: tuple[str, ...]
    specs: tuple  # per coordinate: the parameter's spec (uniform-on-the-box coordinates: None)
    nominal: np.ndarray
    corr_index: np.ndarray  # (k,) coordinates of the correlated inputs, in the copula's order
    chol: np.ndarray | None  # (k, k) Cholesky factor of the copula's matrix

    def __post_init__(self):
        ppf = lambda s, n: jax.jit(jax.vmap(lambda zi: param_of_score(s, n, zi, 1.0)))  # noqa: E731
        object.__setattr__(self, "ppfs", tuple(None if s is None else ppf(s, float(self.nominal[i]))
                                               for i, s in enumerate(self.specs)))  # fmt: skip

    def __call__(self, z) -> np.ndarray:
        z = np.array(z, np.float64, ndmin=2)
        if self.chol is not None:
            z[:, self.corr_index] = z[:, self.corr_index] @ self.chol.T
        x = self.box.to_physical(special.ndtr(z))
        for i, f in enumerate(self.ppfs):
            if f is not None:
                x[:, i] = np.asarray(f(jnp.asarray(z[:, i])))
        return x


def normal_map(spec: RunSpec, box: UncertaintyBox) -> NormalMap:
    """The map of z ~ N(0, I) to the distribution a Monte Carlo sample of `spec` draws (see the module)."""
    check_rare_inputs(spec.config)
    unc = spec.config.uncertainty
    params = unc.get("params", {})
    kinds, specs = [], []
    for key, _ in box.slots:
        p = params.get(key[6:]) if key.startswith("param_") else None
        if p is not None and p["dist"] != "uniform":
            kinds.append(str(p["dist"])), specs.append(p)
        else:
            kinds.append("uniform"), specs.append(None)
    corr = unc.get("correlation")
    index, chol = np.zeros(0, int), None
    if corr:
        where = {key: i for i, (key, _) in enumerate(box.slots)}
        names = list(corr["names"])
        index = np.array([where["payload" if n == "payload" else f"param_{n}"] for n in names], int)
        chol = np.linalg.cholesky(copula_matrix(corr["kind"], corr["matrix"]))
    return NormalMap(box, tuple(kinds), tuple(specs), np.asarray(box.nominal, np.float64), index, chol)


@dataclasses.dataclass
class LimitState:
    """A batch of points z (N, d) -> {y (N,), fail (N,) bool}: the failure surrogate (> 1 fails; the
    intermediate levels' variable) and the failure indicator; `rollouts` counts the points evaluated."""

    fn: Callable
    d: int
    rollouts: int = 0
    seconds: float = 0.0

    def __call__(self, z) -> dict:
        z = np.asarray(z, np.float64)
        t = time.perf_counter()
        out = self.fn(z)
        self.seconds += time.perf_counter() - t
        self.rollouts += len(z)
        return out


def surrogate_levels(s, fail) -> np.ndarray:
    """y of a batch: the surrogate s where the spec holds or not as it says, +inf for a failed sample without a
    finite surrogate, at least 1 where it fails and at most 1 where it does not (so that every failure is
    above every intermediate level b < 1)."""
    s = np.asarray(s, np.float64)
    y = np.where(np.isfinite(s), s, np.where(fail, np.inf, -np.inf))
    return np.where(fail, np.maximum(y, 1.0), np.minimum(y, 1.0))


def rollout_limit_state(spec: RunSpec, box: UncertaintyBox, chunk_size: int, variant: str | None = None
                        ) -> tuple[LimitState, NormalMap]:  # fmt: skip
    """The limit state of ``mc.failure`` on the configured closed loop (observer `variant`) at points z: mapped by
    `normal_map`, run through the batch runner in chunks of `chunk_size` rows per device (one program per
    config, compiled once and cached: every level is a call of it, whatever the failure spec or [rare])."""
    variant = variant or spec.observer.name
    zmap = normal_map(spec, box)
    channels = list(spec.model.channels)
    failure = parse_failure(spec.config.mc.failure, channels=channels)
    key = ("rare-box", variant, spec.config.key_without("mc", "rare", "worst", "sensitivity", "tune", "sweep"),
           spec.model, box.names)  # fmt: skip
    gains = spec.params

    def fn(z):
        x = zmap(z)
        layout = ChunkLayout(len(x), chunk_size, jax.local_device_count())
        entry, _ = compile_chunk(key, lambda on_trace: point_program(spec, box, variant, on_trace),
                                 (x[layout.call([0])], gains))  # fmt: skip
        metrics = group_of(collect({variant: entry}, layout, lambda r: (x[r], gains)), variant)
        fail = failure_mask(failure, metrics, channels)
        with np.errstate(all="ignore"):
            s = np.asarray(failure_surrogate(failure, metrics, np), np.float64)
        return {"y": surrogate_levels(s, fail), "fail": np.asarray(fail, bool), "metrics": metrics}

    return LimitState(fn, box.d), zmap


# ----------------------------------------------------------------------------- estimates


def lognormal_interval(p: float, cov: float, confidence: float) -> tuple[float, float]:
    """[lo, hi] of a lognormal of median p and coefficient of variation cov at `confidence` (two-sided)."""
    if not (p > 0 and np.isfinite(cov)):
        return (0.0, float("nan")) if p == 0 else (float("nan"), float("nan"))
    s = math.sqrt(math.log1p(cov**2))
    k = float(stats.norm.ppf(0.5 + confidence / 2))
    return p * math.exp(-k * s), p * math.exp(k * s)


def chain_gamma(indicator: np.ndarray) -> float:
    """Au & Beck's correlation factor γ of an indicator along Markov chains (chains, Ns): 2 Σ_τ (1 − τ/Ns) ρ(τ),
    ρ(τ) = R(τ)/R(0), R(τ) = mean over the chains' pairs τ apart of I_k·I_{k+τ} − p²."""
    ind = np.asarray(indicator, np.float64)
    n_chains, ns = ind.shape
    p = ind.mean()
    r0 = p * (1 - p)
    if ns < 2 or r0 <= 0:
        return 0.0
    g = 0.0
    for tau in range(1, ns):
        r = np.sum(ind[:, : ns - tau] * ind[:, tau:]) / (n_chains * (ns - tau)) - p**2
        g += (1 - tau / ns) * r / r0
    return max(2.0 * g, 0.0)


def level_threshold(y: np.ndarray, n_seeds: int) -> float:
    """The (1 − p0) quantile of y: midway between its n_seeds-th and (n_seeds + 1)-th largest values."""
    top = np.sort(y)[::-1]
    a, b = top[n_seeds - 1], top[n_seeds]
    if np.isinf(a) and np.isinf(b):
        return float(a)
    return float(b if not np.isfinite(a) else a if not np.isfinite(b) else 0.5 * (a + b))


# ----------------------------------------------------------------------------- subset simulation


def subset_simulation(g: LimitState, n: int, p0: float, max_levels: int, seed: int, target_acceptance: float = 0.44,
                      confidence: float = 0.95, phase=run_now) -> dict:  # fmt: skip
    """Subset simulation of P(fail) (see the module): {estimate, cov, ci_low, ci_high, converged, rollouts,
    levels: [ {z (N, d), y, fail (N,), chain, step (N,), threshold, p, gamma, delta, accept (Ns−1,),
    lam (Ns−1,), sigma (d,)} per level ]} (level 0: independent samples; chain −1). `phase(c, name,
    compute)`: how level c is computed (the job journals it)."""
    d, n_chains = g.d, round(n * p0)
    ns = n // n_chains

    def first():
        z = level_rng(seed, SUBSET, 0).standard_normal((n, d))
        out = g(z)
        return {"z": z, "y": out["y"], "fail": out["fail"], "chain": np.full(n, -1), "step": np.zeros(n, int),
                "accept": np.zeros(0), "lam": np.zeros(0), "sigma": np.zeros(d), "level_threshold": -np.inf,
                "rollouts": n}  # fmt: skip

    levels = [phase(0, "subset level 0", first)]
    lam = 0.6
    while True:
        cur = levels[-1]
        j = len(levels)
        y, fail = np.asarray(cur["y"]), np.asarray(cur["fail"], bool)
        if fail.sum() >= n_chains or j >= max_levels:
            break
        b = level_threshold(y, n_chains)
        if not np.isfinite(b):
            break
        above = np.flatnonzero(y > b)
        if not len(above):
            break
        order = above[np.argsort(-y[above], kind="stable")]
        seeds = order[np.arange(n_chains) % len(order)]  # ties at b: the seeds above it, repeated
        if len(cur["lam"]):
            lam = float(cur["lam"][-1])

        def step_level(seeds=seeds, b=b, lam0=lam, cur=cur, j=j):
            rng = level_rng(seed, SUBSET, j)
            z0 = np.asarray(cur["z"])[seeds]
            sig_hat = np.std(z0, axis=0)
            sig_hat = np.where(sig_hat > 0, sig_hat, 1.0)
            zc, yc, fc = z0.copy(), np.asarray(cur["y"])[seeds], np.asarray(cur["fail"], bool)[seeds]
            zs, ys, fs = [zc], [yc], [fc]
            accs, lams, lam_k = [], [], lam0
            for k in range(1, ns):
                sigma = np.minimum(lam_k * sig_hat, 1.0)
                rho = np.sqrt(1 - sigma**2)
                prop = rho * zc + sigma * rng.standard_normal(zc.shape)
                out = g(prop)
                acc = out["y"] > b
                zc = np.where(acc[:, None], prop, zc)
                yc = np.where(acc, out["y"], yc)
                fc = np.where(acc, out["fail"], fc)
                zs.append(zc), ys.append(yc), fs.append(fc)
                a = float(np.mean(acc))
                accs.append(a), lams.append(lam_k)
                lam_k = float(np.exp(np.log(lam_k) + (a - target_acceptance) / math.sqrt(k)))
            # the level's samples chain by chain: (chains, Ns) -> N rows
            z = np.stack(zs, 1).reshape(-1, d)
            return {"z": z, "y": np.stack(ys, 1).reshape(-1), "fail": np.stack(fs, 1).reshape(-1),
                    "chain": np.repeat(np.arange(n_chains), ns), "step": np.tile(np.arange(ns), n_chains),
                    "accept": np.array(accs), "lam": np.array(lams + [lam_k]),
                    "sigma": np.minimum(lam0 * sig_hat, 1.0), "level_threshold": b,
                    "rollouts": n_chains * (ns - 1)}  # fmt: skip

        levels.append(phase(j, f"subset level {j}", step_level))
    return subset_estimate(levels, n_chains, ns, confidence)


def subset_estimate(levels: list[dict], n_chains: int, ns: int, confidence: float) -> dict:
    """The estimate of subset simulation's levels (`subset_simulation`): each level's conditional probability of
    the next level (the last: of failure), its γ and δ, the product, its CoV and interval."""
    out_levels, log_p, delta2 = [], 0.0, 0.0
    last = len(levels) - 1
    converged = bool(np.asarray(levels[-1]["fail"]).sum() >= n_chains)
    for j, lev in enumerate(levels):
        y, fail = np.asarray(lev["y"]), np.asarray(lev["fail"], bool)
        n = len(y)
        if j < last:
            b = float(levels[j + 1]["level_threshold"])
            ind = y > b
        else:
            b, ind = 1.0, fail
        p = float(ind.mean())
        gamma = chain_gamma(ind.reshape(n_chains, ns)) if j > 0 else 0.0
        delta = math.sqrt((1 - p) / (n * p) * (1 + gamma)) if p > 0 else float("inf")
        out_levels.append({**lev, "threshold": b, "p": p, "gamma": gamma, "delta": delta})
        log_p += math.log(p) if p > 0 else -math.inf
        delta2 += delta**2
    est = math.exp(log_p)
    cov = math.sqrt(delta2)
    lo, hi = lognormal_interval(est, cov, confidence)
    rollouts = int(sum(int(lev["rollouts"]) for lev in levels))
    return {"estimate": est, "cov": cov, "ci_low": lo, "ci_high": hi, "converged": converged, "rollouts": rollouts,
            "levels": out_levels}  # fmt: skip


def most_probable_failure(levels: list[dict]) -> np.ndarray | None:
    """The failure sample of smallest |z| among subset simulation's levels (an estimate of the design point),
    or None without one."""
    z = np.concatenate([np.asarray(lev["z"]) for lev in levels])
    fail = np.concatenate([np.asarray(lev["fail"], bool) for lev in levels])
    if not fail.any():
        return None
    zf = z[fail]
    return zf[int(np.argmin(np.sum(zf**2, 1)))]


# ----------------------------------------------------------------------------- importance sampling


def log_weights(z, mu, s) -> np.ndarray:
    """log φ(z) − log q(z) of q = N(mu, diag(s²)), per row of z (N, d)."""
    z = np.asarray(z)
    return np.sum(-0.5 * z**2 + 0.5 * ((z - mu) / s) ** 2 + np.log(s), axis=1)


def cross_entropy(g: LimitState, d: int, n: int, rho: float, iterations: int, seed: int, mu0=None,
                  fit_std: bool = False, phase=run_now) -> dict:  # fmt: skip
    """Multi-level cross-entropy (see the module): {mu (d,), s (d,), converged, iterations: [ {z (n, d), y, fail,
    mu, s (the density sampled), level (the elite threshold; 1: the failure), elites, next_mu, next_s} ]}.
    Iteration t is `phase(t, ...)`."""
    mu = np.zeros(d) if mu0 is None else np.asarray(mu0, np.float64)
    s = np.ones(d)
    its, converged = [], False
    n_elite = max(int(math.ceil(rho * n)), 2)
    for t in range(iterations):

        def step(t=t, mu=mu, s=s):
            z = mu + s * level_rng(seed, IMPORTANCE, t).standard_normal((n, d))
            out = g(z)
            y, fail = out["y"], np.asarray(out["fail"], bool)
            if fail.sum() >= n_elite:
                level, elite = 1.0, fail
            else:
                level = float(np.sort(y)[::-1][n_elite - 1])
                elite = y >= level
            lw = log_weights(z, mu, s)[elite]
            w = np.exp(lw - lw.max())
            w /= w.sum()
            ze = z[elite]
            new_mu = w @ ze
            new_s = np.sqrt(np.maximum(w @ (ze - new_mu) ** 2, 1e-4)) if fit_std else s
            return {"z": z, "y": y, "fail": fail, "mu": mu, "s": s, "level": level, "elites": int(elite.sum()),
                    "next_mu": new_mu, "next_s": new_s, "rollouts": n}  # fmt: skip

        it = phase(t, f"cross-entropy iteration {t}", step)
        its.append(it)
        mu, s = np.asarray(it["next_mu"]), np.asarray(it["next_s"])
        if float(it["level"]) >= 1.0:
            converged = True
            break
    return {"mu": mu, "s": s, "converged": converged, "iterations": its}


def importance_estimate(g: LimitState, mu, s, m: int, seed: int, confidence: float = 0.95,
                        phase=run_now) -> dict:  # fmt: skip
    """The final importance-sampling estimate with q = N(mu, diag(s²)), m samples: {estimate, cov, ci_low,
    ci_high, ess (of the failures' weights), z (m, d), y, fail, log_w (m,)}."""

    def final():
        z = mu + s * level_rng(seed, IMPORTANCE, FINAL_LEVEL).standard_normal((m, len(mu)))
        out = g(z)
        return {"z": z, "y": out["y"], "fail": out["fail"], "log_w": log_weights(z, mu, s), "rollouts": m}

    f = phase(FINAL_LEVEL, "importance sampling", final)
    fail = np.asarray(f["fail"], bool)
    v = np.where(fail, np.exp(np.asarray(f["log_w"])), 0.0)
    est = float(v.mean())
    cov = float(v.std() / (math.sqrt(m) * est)) if est > 0 else float("inf")
    wf = v[fail]
    ess = float(wf.sum() ** 2 / np.sum(wf**2)) if wf.size else 0.0
    lo, hi = lognormal_interval(est, cov, confidence)
    return {**f, "estimate": est, "cov": cov, "ci_low": lo, "ci_high": hi, "ess": ess}


def plain_mc_samples(p: float, cov: float) -> float:
    """The samples plain Monte Carlo needs for the coefficient of variation `cov` at P = p: (1 − p)/(p·cov²)."""
    return (1 - p) / (p * cov**2) if p > 0 and cov > 0 else float("nan")
