"""Rare failure probabilities: subset simulation and cross-entropy importance sampling in standard normal space.

**The space.** Every box coordinate (`mmjax.engine.box.UncertaintyBox`) gets a standard normal z_i; the
inputs are x_i = F_i⁻¹(Φ(z_i)) through the marginal a Monte Carlo sample draws it from (`normal_map`):
uniform over the box range for payload, friction, offsets, disturbances, delays (rounded to whole
periods as the sampler's), biases and uniform parameters; the truncated normal, lognormal, beta,
triangular and data parameters through their own quantile (`mmjax.config.marginals.Marginal.of_score`,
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

**Importance sampling** (`cross_entropy`, `importance_estimate`): a Gaussian mixture q = Σ_k π_k N(μ_k,
diag(s_k²)) fitted by multi-level cross-entropy (Rubinstein; ρ = ``ce_rho``) so that it can hold several
failure regions (as the CE with Gaussian mixtures of Geyer, Papaioannou & Straub 2019): it starts from the
mixture fitted to subset simulation's distinct failure samples (draws of φ given failure; ``method = "both"``)
or from N(0, I); each iteration samples q, takes the level min(the (1 − ρ) quantile of y, the failure) and
refits the mixture to the elites weighted by φ/q (`fit_mixture`: weighted k-means++ then weighted EM for
every K ≤ ``ce_components``, the K of least BIC; the means only, std 1, unless ``ce_std``); it stops at the
iteration whose elites are failures (converged). The final estimate P = mean(1_F·φ/q) over
``final_samples`` fresh samples of q, CoV = std(1_F·φ/q) / (√M·P), is reported only when the cross-entropy
converged and the weights pass their diagnostics (`weight_diagnostics`: ESS / M, the largest weight's
share, the first half's CoV against the whole's); otherwise it is NaN with a status that says why.
``method = "both"`` compares the two intervals (`compare_intervals`). ``max_rollouts`` bounds each method:
subset simulation runs no level that would pass it, the cross-entropy no iteration that would leave less
than min(``final_samples``, max_rollouts / 2) for the final sample, which takes what is left up to
``final_samples``.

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
    marginals: tuple  # per coordinate: the parameter's `Marginal` (uniform-on-the-box coordinates: None)
    nominal: np.ndarray
    corr_index: np.ndarray  # (k,) coordinates of the correlated inputs, in the copula's order
    chol: np.ndarray | None  # (k, k) Cholesky factor of the copula's matrix

    def __post_init__(self):
        ppf = lambda m, n: jax.jit(jax.vmap(lambda zi: param_of_score(m, n, zi, 1.0)))  # noqa: E731
        object.__setattr__(
            self,
            "ppfs",
            tuple(None if m is None else ppf(m, float(self.nominal[i])) for i, m in enumerate(self.marginals)),
        )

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
    kinds, marginals = [], []
    for key, _ in box.slots:  # a uniform marginal (`Marginal.box_uniform`) is uniform over its box range
        m = unc.params.get(key[6:]) if key.startswith("param_") else None
        if m is not None and not m.box_uniform:
            kinds.append(m.kind), marginals.append(m)
        else:
            kinds.append("uniform"), marginals.append(None)
    corr = unc.correlation
    index, chol = np.zeros(0, int), None
    if corr:
        where = {key: i for i, (key, _) in enumerate(box.slots)}
        index = np.array([where[d] for d in corr.draws], int)
        chol = corr.cholesky
    return NormalMap(box, tuple(kinds), tuple(marginals), np.asarray(box.nominal, np.float64), index, chol)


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


def rollout_limit_state(
    spec: RunSpec, box: UncertaintyBox, chunk_size: int, variant: str | None = None
) -> tuple[LimitState, NormalMap]:
    """The limit state of ``mc.failure`` on the configured closed loop (observer `variant`) at points z: mapped by
    `normal_map`, run through the batch runner in chunks of `chunk_size` rows per device (one program per
    config, compiled once and cached: every level is a call of it, whatever the failure spec or [rare])."""
    variant = variant or spec.observer.name
    zmap = normal_map(spec, box)
    channels = list(spec.model.channels)
    failure = parse_failure(spec.config.mc.failure, channels=channels)
    key = (
        "rare-box",
        variant,
        spec.config.key_without("mc", "rare", "worst", "sensitivity", "tune", "sweep"),
        spec.model,
        box.names,
        spec.monitor(),  # the robustness of mc.requirement is computed inside the chunk
    )
    gains = spec.params

    def fn(z):
        x = zmap(z)
        layout = ChunkLayout(len(x), chunk_size, jax.local_device_count())
        entry, _ = compile_chunk(
            key, lambda on_trace: point_program(spec, box, variant, on_trace), (x[layout.call([0])], gains)
        )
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


def subset_simulation(
    g: LimitState,
    n: int,
    p0: float,
    max_levels: int,
    seed: int,
    target_acceptance: float = 0.44,
    confidence: float = 0.95,
    max_rollouts: int = 0,
    phase=run_now,
) -> dict:
    """Subset simulation of P(fail) (see the module), within `max_rollouts` (0: no budget; a level that would
    pass it is not run): {estimate, cov, ci_low, ci_high, converged, status ("converged" or "not converged:
    why"), budget_reached, rollouts, levels: [ {z (N, d), y, fail (N,), chain, step (N,), threshold, p, gamma,
    delta, accept (Ns−1,), lam (Ns−1,), sigma (d,)} per level ]} (level 0: independent samples; chain −1).
    `phase(c, name, compute)`: how level c is computed (the job journals it)."""
    d, n_chains = g.d, round(n * p0)
    ns = n // n_chains

    def first():
        z = level_rng(seed, SUBSET, 0).standard_normal((n, d))
        out = g(z)
        return {
            "z": z,
            "y": out["y"],
            "fail": out["fail"],
            "chain": np.full(n, -1),
            "step": np.zeros(n, int),
            "accept": np.zeros(0),
            "lam": np.zeros(0),
            "sigma": np.zeros(d),
            "level_threshold": -np.inf,
            "rollouts": n,
        }

    levels = [phase(0, "subset level 0", first)]
    lam, stop = 0.6, ""
    while True:
        cur = levels[-1]
        j = len(levels)
        y, fail = np.asarray(cur["y"]), np.asarray(cur["fail"], bool)
        if fail.sum() >= n_chains:
            break
        if j >= max_levels:
            stop = f"rare.max_levels = {max_levels} levels reached"
            break
        if max_rollouts and n + j * n_chains * (ns - 1) > max_rollouts:
            stop = f"rare.max_rollouts = {max_rollouts} reached: level {j} would pass it"
            break
        b = level_threshold(y, n_chains)
        above = np.flatnonzero(y > b) if np.isfinite(b) else np.zeros(0, int)
        if not len(above):
            stop = f"level {j - 1}'s surrogate has no finite level above which to go on"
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
            return {
                "z": z,
                "y": np.stack(ys, 1).reshape(-1),
                "fail": np.stack(fs, 1).reshape(-1),
                "chain": np.repeat(np.arange(n_chains), ns),
                "step": np.tile(np.arange(ns), n_chains),
                "accept": np.array(accs),
                "lam": np.array(lams + [lam_k]),
                "sigma": np.minimum(lam0 * sig_hat, 1.0),
                "level_threshold": b,
                "rollouts": n_chains * (ns - 1),
            }

        levels.append(phase(j, f"subset level {j}", step_level))
    out = subset_estimate(levels, n_chains, ns, confidence)
    status = "converged" if out["converged"] else f"not converged: {stop}; the estimate counts its last level"
    return {**out, "status": status, "budget_reached": stop.startswith("rare.max_rollouts")}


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
    return {
        "estimate": est,
        "cov": cov,
        "ci_low": lo,
        "ci_high": hi,
        "converged": converged,
        "rollouts": rollouts,
        "levels": out_levels,
    }


def failure_samples(levels: list[dict]) -> np.ndarray:
    """The distinct failure samples z (K, d) of subset simulation's levels (a chain repeats a state it does not
    leave), in the order found: approximately draws of φ given failure."""
    z = np.concatenate([np.asarray(lev["z"]) for lev in levels])
    fail = np.concatenate([np.asarray(lev["fail"], bool) for lev in levels])
    zf = z[fail]
    _, first = np.unique(zf, axis=0, return_index=True)
    return zf[np.sort(first)]


# ----------------------------------------------------------------------------- importance sampling

CLUSTER = 2  # the stream of the mixture fits' k-means++ starts (`level_rng`)
START_LEVEL = FINAL_LEVEL + 1  # the level of the fit to subset simulation's failure samples (stream CLUSTER)
EM_STEPS = 200  # at most, per fit
LLOYD_STEPS = 20  # of the weighted k-means before EM
STD_FLOOR = 1e-2  # of a fitted component's std (ce_std)
MIN_COMPONENT_WEIGHT = 1e-3  # EM drops a component of less weight


def standard_density(d: int) -> dict:
    """The mixture {pi (1,), mu (1, d), s (1, d)} of the standard normal itself, in d dimensions."""
    return {"pi": np.ones(1), "mu": np.zeros((1, d)), "s": np.ones((1, d))}


def component_logpdf(z, mu, s) -> np.ndarray:
    """log N(z; mu_k, diag(s_k²)) + d/2·log 2π per row of z (N, d) and component (K,): (N, K)."""
    z = np.asarray(z, np.float64)[:, None, :]
    return np.sum(-0.5 * ((z - mu[None]) / s[None]) ** 2 - np.log(s)[None], axis=2)


def mixture_logpdf(z, pi, mu, s) -> np.ndarray:
    """log q(z) + d/2·log 2π of the mixture q = Σ_k pi_k N(mu_k, diag(s_k²)), per row of z (N, d)."""
    with np.errstate(divide="ignore"):
        return special.logsumexp(component_logpdf(z, mu, s) + np.log(pi)[None], axis=1)


def log_weights(z, pi, mu, s) -> np.ndarray:
    """log φ(z) − log q(z) of the mixture q (`mixture_logpdf`), per row of z (N, d)."""
    return np.sum(-0.5 * np.asarray(z) ** 2, axis=1) - mixture_logpdf(z, pi, mu, s)


def sample_mixture(rng: np.random.Generator, n: int, pi, mu, s) -> tuple[np.ndarray, np.ndarray]:
    """n points of the mixture (z (n, d), their component (n,)): the normals first, then the components."""
    mu, s = np.asarray(mu), np.asarray(s)
    e = rng.standard_normal((n, mu.shape[1]))
    c = rng.choice(len(pi), size=n, p=np.asarray(pi) / np.sum(pi))
    return mu[c] + s[c] * e, c


def _kmeans(z, w, k, rng) -> np.ndarray:
    """Weighted k-means (k-means++ start from `rng`, then Lloyd): at most k centers (k, d); fewer when the
    points with weight are fewer than k distinct ones."""
    centers = [z[rng.choice(len(z), p=w)]]
    for _ in range(k - 1):
        d2 = np.min(np.sum((z[:, None, :] - np.array(centers)[None]) ** 2, axis=2), axis=1) * w
        if d2.sum() <= 0:
            break
        centers.append(z[rng.choice(len(z), p=d2 / d2.sum())])
    c = np.array(centers)
    for _ in range(LLOYD_STEPS):
        label = np.argmin(np.sum((z[:, None, :] - c[None]) ** 2, axis=2), axis=1)
        mass = np.bincount(label, w, len(c))
        keep = mass > 0
        c = np.stack([np.bincount(label, w * z[:, i], len(c)) for i in range(z.shape[1])], 1)[keep] / mass[keep, None]
    return c


def _em(z, w, centers, fit_std: bool) -> dict:
    """Weighted EM of a diagonal Gaussian mixture from `centers` (std 1, equal weights): {pi, mu, s, ll} with ll
    = Σ w_i log q(z_i) (+ d/2·log 2π). Mean only (s = 1) unless `fit_std`."""
    mu = np.array(centers, np.float64)
    s, pi = np.ones_like(mu), np.full(len(mu), 1.0 / len(mu))
    ll_old = -np.inf
    for _ in range(EM_STEPS):
        logr = component_logpdf(z, mu, s) + np.log(pi)[None]
        ll_i = special.logsumexp(logr, axis=1)
        wr = w[:, None] * np.exp(logr - ll_i[:, None])
        nk = wr.sum(0)
        keep = nk > MIN_COMPONENT_WEIGHT
        wr, nk = wr[:, keep], nk[keep]
        pi = nk / nk.sum()
        mu = (wr.T @ z) / nk[:, None]
        s = np.sqrt(np.maximum((wr.T @ z**2) / nk[:, None] - mu**2, STD_FLOOR**2)) if fit_std else np.ones_like(mu)
        ll = float(w @ ll_i)
        if abs(ll - ll_old) <= 1e-10 * max(abs(ll), 1.0):
            break
        ll_old = ll
    ll = float(w @ mixture_logpdf(z, pi, mu, s))
    return {"pi": pi, "mu": mu, "s": s, "ll": ll}


def fit_mixture(z, w, components: int, fit_std: bool, rng: np.random.Generator) -> dict:
    """The Gaussian mixture {pi (K,), mu (K, d), s (K, d)} fitted to the points z (n, d) weighted by w (n,) ≥ 0:
    for every K ≤ `components`, weighted k-means (k-means++ from `rng`) then weighted EM (`_em`); the K of the
    least BIC = −2·n_e·Σ w̃ log q + p·ln n_e (n_e = (Σw)²/Σw², the weights' effective size; p = K·d means
    (and K·d stds with `fit_std`) + K − 1 weights). Separate failure regions get a component each."""
    z, w = np.asarray(z, np.float64), np.asarray(w, np.float64)
    w = w / w.sum()
    n_e = 1.0 / float(np.sum(w**2))
    best = None
    for k in range(1, min(components, int(np.count_nonzero(w))) + 1):
        m = _em(z, w, _kmeans(z, w, k, rng), fit_std)
        kk, d = m["mu"].shape
        p = kk * d * (2 if fit_std else 1) + kk - 1
        m["bic"] = -2 * n_e * m["ll"] + p * math.log(max(n_e, 1.0 + 1e-12))
        if best is None or m["bic"] < best["bic"]:
            best = m
    return {k: best[k] for k in ("pi", "mu", "s")}


def cross_entropy(
    g: LimitState,
    d: int,
    n: int,
    rho: float,
    iterations: int,
    seed: int,
    init: dict | None = None,
    fit_std: bool = False,
    components: int = 4,
    max_rollouts: int = 0,
    reserve: int = 0,
    phase=run_now,
) -> dict:
    """Multi-level cross-entropy with a Gaussian mixture (see the module): from `init` {pi, mu, s} (None: the
    standard normal), each iteration samples the mixture, takes the level min(the (1 − rho) quantile of y, the
    failure) and refits the mixture to the elites weighted by φ/q (`fit_mixture`, at most `components`); it
    stops at the iteration whose elites are failures (converged), after `iterations`, or before an iteration
    that would leave less than `reserve` of `max_rollouts` (0: no budget) for the final sample.
    -> {pi, mu, s (the last fit), converged, reason, budget_reached, rollouts, iterations: [ {z (n, d), y, fail,
    component (n,), pi, mu, s (the mixture sampled), level (1: the failure), elites, next_pi, next_mu, next_s} ]}.
    Iteration t is `phase(t, ...)`."""
    q = {k: np.asarray(v, np.float64) for k, v in (init or standard_density(d)).items()}
    its, converged, budget = [], False, False
    n_elite = max(int(math.ceil(rho * n)), 2)
    for t in range(iterations):
        if max_rollouts and n * (t + 1) + reserve > max_rollouts:
            budget = True
            break

        def step(t=t, q=q):
            z, comp = sample_mixture(level_rng(seed, IMPORTANCE, t), n, q["pi"], q["mu"], q["s"])
            out = g(z)
            y, fail = out["y"], np.asarray(out["fail"], bool)
            if fail.sum() >= n_elite:
                level, elite = 1.0, fail
            else:
                level = float(np.sort(y)[::-1][n_elite - 1])
                elite = y >= level
            lw = log_weights(z, q["pi"], q["mu"], q["s"])[elite]
            nxt = fit_mixture(z[elite], np.exp(lw - lw.max()), components, fit_std, level_rng(seed, CLUSTER, t))
            return {
                "z": z,
                "y": y,
                "fail": fail,
                "component": comp,
                **q,
                "level": level,
                "elites": int(elite.sum()),
                **{f"next_{k}": v for k, v in nxt.items()},
                "rollouts": n,
            }

        it = phase(t, f"cross-entropy iteration {t}", step)
        its.append(it)
        q = {k: np.asarray(it[f"next_{k}"]) for k in ("pi", "mu", "s")}
        if float(it["level"]) >= 1.0:
            converged = True
            break
    if converged:
        reason = ""
    elif budget:
        reason = (
            f"the cross-entropy had not reached the failure domain after {len(its)} iterations when "
            f"rare.max_rollouts = {max_rollouts} left no more"
        )
    else:
        reason = f"the cross-entropy did not reach the failure domain in rare.ce_iterations = {iterations}"
    return {
        **q,
        "converged": converged,
        "reason": reason,
        "budget_reached": budget,
        "iterations": its,
        "rollouts": n * len(its),
    }


# the default limits of the final weights' diagnostics (`weight_diagnostics`; [rare] sets them)
MIN_ESS_FRACTION, MAX_WEIGHT_SHARE, MAX_COV_RATIO = 0.01, 0.05, 1.5


def weight_diagnostics(v: np.ndarray) -> dict:
    """Diagnostics of the importance-sampling terms v = 1_F·φ/q (M,): {ess, ess_fraction (ESS / M, ESS =
    (Σv)²/Σv²: = 1/(1 + M·CoV²)), max_weight_share (max v / Σv), cov_half (the CoV of the first half's
    estimate), cov_ratio (cov_half / (CoV·√(M / (M//2))): 1 where the CoV falls as 1/√M)}."""
    v = np.asarray(v, np.float64)
    m, total = len(v), float(v.sum())
    if total <= 0:
        return {
            "ess": 0.0,
            "ess_fraction": 0.0,
            "max_weight_share": float("nan"),
            "cov_half": float("inf"),
            "cov_ratio": float("nan"),
        }
    ess = total**2 / float(np.sum(v**2))
    half = v[: m // 2]
    cov = float(v.std() / (math.sqrt(m) * v.mean()))
    cov_half = float(half.std() / (math.sqrt(len(half)) * half.mean())) if half.sum() > 0 else float("inf")
    ratio = cov_half / (cov * math.sqrt(m / len(half))) if cov > 0 else 1.0 if cov_half == 0 else float("inf")
    return {
        "ess": ess,
        "ess_fraction": ess / m,
        "max_weight_share": float(v.max()) / total,
        "cov_half": cov_half,
        "cov_ratio": ratio,
    }


def importance_estimate(
    g: LimitState,
    q: dict,
    m: int,
    seed: int,
    confidence: float = 0.95,
    converged: bool = True,
    reason: str = "",
    min_ess_fraction: float = MIN_ESS_FRACTION,
    max_weight_share: float = MAX_WEIGHT_SHARE,
    max_cov_ratio: float = MAX_COV_RATIO,
    phase=run_now,
) -> dict:
    """The final importance-sampling estimate with the mixture q {pi, mu, s}, m samples: P = mean(1_F·φ/q),
    CoV = std(1_F·φ/q)/(√m·P), reported only when the cross-entropy `converged` and the weights pass their
    diagnostics (`weight_diagnostics`: ESS / m ≥ `min_ess_fraction`, the largest weight's share ≤
    `max_weight_share`, the CoV ratio within [1/`max_cov_ratio`, `max_cov_ratio`]); otherwise estimate, cov,
    ci_low, ci_high are NaN and status says why. -> {estimate, cov, ci_low, ci_high, status ("converged" or
    "not converged: ..."), raw_estimate, raw_cov (whether reported or not), the diagnostics, component_share
    (K,) (each component's share of Σ 1_F·φ/q), z (m, d), y, fail, component, log_w (m,)}."""

    def final():
        z, comp = sample_mixture(level_rng(seed, IMPORTANCE, FINAL_LEVEL), m, q["pi"], q["mu"], q["s"])
        out = g(z)
        return {
            "z": z,
            "y": out["y"],
            "fail": out["fail"],
            "component": comp,
            "log_w": log_weights(z, q["pi"], q["mu"], q["s"]),
            "rollouts": m,
        }

    f = phase(FINAL_LEVEL, "importance sampling", final)
    fail = np.asarray(f["fail"], bool)
    v = np.where(fail, np.exp(np.asarray(f["log_w"])), 0.0)
    est = float(v.mean())
    cov = float(v.std() / (math.sqrt(m) * est)) if est > 0 else float("inf")
    diag = weight_diagnostics(v)
    reasons = [] if converged else [reason or "the cross-entropy did not converge"]
    if est == 0:
        reasons.append(f"no failure among the {m} final samples")
    else:
        if diag["ess_fraction"] < min_ess_fraction:
            reasons.append(
                f"ESS / M = {diag['ess_fraction']:.3g} (ESS {diag['ess']:.3g} of {m}) is below "
                f"rare.min_ess_fraction = {min_ess_fraction:g}"
            )
        if diag["max_weight_share"] > max_weight_share:
            reasons.append(
                f"the largest weight is {diag['max_weight_share']:.3g} of the sum, above "
                f"rare.max_weight_share = {max_weight_share:g}"
            )
        if not 1 / max_cov_ratio <= diag["cov_ratio"] <= max_cov_ratio:
            reasons.append(
                f"the CoV of the first half is {diag['cov_ratio']:.3g} times what 1/√M predicts "
                f"from the whole's, outside [1/{max_cov_ratio:g}, {max_cov_ratio:g}] "
                "(rare.max_cov_ratio)"
            )
    ok = not reasons
    lo, hi = lognormal_interval(est, cov, confidence) if ok else (float("nan"), float("nan"))
    nan = float("nan")
    comp = np.asarray(f["component"], int)
    share = np.bincount(comp, v, len(q["pi"])) / v.sum() if v.sum() > 0 else np.zeros(len(q["pi"]))
    return {
        **f,
        "estimate": est if ok else nan,
        "cov": cov if ok else nan,
        "ci_low": lo,
        "ci_high": hi,
        "status": "converged" if ok else "not converged: " + "; ".join(reasons),
        "raw_estimate": est,
        "raw_cov": cov,
        **diag,
        "component_share": share,
    }


def compare_intervals(a: dict, b: dict) -> str:
    """Whether two estimates' intervals [ci_low, ci_high] overlap: "overlap", "disjoint", or "not compared: ..."
    where one has no finite interval (not converged, or no failure found)."""
    bounds = [(float(r["ci_low"]), float(r["ci_high"])) for r in (a, b)]
    if not all(np.isfinite(lo) and np.isfinite(hi) for lo, hi in bounds):
        return "not compared: an estimate has no interval"
    (lo1, hi1), (lo2, hi2) = bounds
    return "overlap" if lo1 <= hi2 and lo2 <= hi1 else "disjoint"


def plain_mc_samples(p: float, cov: float) -> float:
    """The samples plain Monte Carlo needs for the coefficient of variation `cov` at P = p: (1 − p)/(p·cov²)."""
    return (1 - p) / (p * cov**2) if p > 0 and cov > 0 else float("nan")
