"""Dependent inputs and the beta, triangular and data marginals, drawn per sample.

``[uncertainty.correlation]`` (validated in `mmjax.config.dependence`) correlates drawn scalars
(parameters, the payload) through a Gaussian copula, per sample: from the sample's own key
(the ``copula`` family of `mmjax.engine.sampling`), z = L·N(0, I) with L the Cholesky factor of
the copula's matrix R, u = Φ(z), and each named input x = F⁻¹(u) through its own marginal
(`param_of_score`: uniform, truncated normal, lognormal, beta, triangular, data; the payload's
uniform). Each marginal is kept exactly; a requested rank (Spearman) correlation ρ_s is met in
distribution: R = 2 sin(π ρ_s / 6) between continuous marginals (exact for a Gaussian copula), and
where a ``data`` marginal's ties lower the rank correlation, the R that gives ρ_s with them
(`mmjax.config.dependence.copula_matrix`; one out of the ties' reach is refused at validation).

Iman–Conover is not used: it rearranges a whole batch of draws to reach the target ranks, so
sample i would depend on the other samples drawn with it (the batch size, the chunking), and
sample i must depend on (seed, i) alone. Inputs not named in the correlation keep their
independent draws bit for bit.

The independent new marginals (`draw_param`): beta nominal·(1 + rel·(2B − 1)), B ~ Beta(a, b);
triangular nominal·(1 + rel·T), T triangular on [−1, 1] with mode ``mode / rel``; data: one of the
``values``, uniformly (in the copula: the empirical quantile of u). The uncertainty scale s
(`UncertaintyScales.params`) multiplies rel, and scales a data value geometrically around the
nominal, nominal·(x / nominal)^s (positive for every s; x itself at s = 1).
"""

from __future__ import annotations

from collections.abc import Mapping

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.special import ndtr

from mmjax.config.dependence import copula_matrix, correlation_marginals
from mmjax.core.marginals import beta_ppf, empirical_ppf, triangular_ppf, truncated_normal_ppf

F64 = jnp.float64


def _mode(spec) -> float:
    return spec["mode"] / spec["rel"] if spec["rel"] > 0 else 0.0


def _data_value(spec, nominal, x, s):
    """A data value x scaled geometrically around the nominal by s (x itself at s = 1)."""
    return jnp.where(s == 1, x, nominal * jnp.exp(s * jnp.log(x / nominal)))


def draw_param(spec: Mapping, nominal, key, s):
    """An independent draw of a ``beta``, ``triangular`` or ``data`` parameter (scalar), scale s."""
    dist = spec["dist"]
    if dist == "beta":
        return nominal * (1 + s * spec["rel"] * (2 * jax.random.beta(key, spec["a"], spec["b"], (), F64) - 1))
    if dist == "triangular":
        u = jax.random.uniform(key, (), F64)
        return nominal * (1 + s * spec["rel"] * triangular_ppf(u, _mode(spec)))
    if dist == "data":
        values = jnp.asarray(spec["values"], F64)
        return _data_value(spec, nominal, values[jax.random.randint(key, (), 0, values.shape[0])], s)
    raise ValueError(f"draw_param: no independent draw here for dist {dist!r}")


def param_of_score(spec: Mapping, nominal, z, s):
    """The parameter value whose marginal quantile is Φ(z), for a standard-normal score z (scalar)."""
    dist = spec["dist"]
    if dist == "lognormal":
        return nominal * jnp.exp(s * spec["sigma"] * z)  # F⁻¹(Φ(z)) = exp(σ z), no round trip
    u = ndtr(z)
    if dist == "uniform":
        return nominal * (1 + s * spec["rel"] * (2 * u - 1))
    if dist == "normal":  # untruncated: z itself; truncated at ±trunc σ: its quantile
        z = z if spec.get("trunc") is None else truncated_normal_ppf(u, spec["trunc"])
        return nominal * (1 + s * spec["rel"] * z)
    if dist == "beta":
        return nominal * (1 + s * spec["rel"] * (2 * beta_ppf(u, spec["a"], spec["b"]) - 1))
    if dist == "triangular":
        return nominal * (1 + s * spec["rel"] * triangular_ppf(u, _mode(spec)))
    if dist == "data":
        return _data_value(spec, nominal, empirical_ppf(u, np.sort(np.asarray(spec["values"], np.float64))), s)
    raise ValueError(f"param_of_score: {dist!r} is not a drawn marginal")


def copula_draws(unc: Mapping, nominal, key, sc) -> dict:
    """The correlated inputs of one sample, draw name (``param_<name>``, ``payload``) -> value.

    unc: resolved ``[uncertainty]`` with a ``correlation``; nominal: the nominal parameters;
    key: the sample's copula key; sc: `UncertaintyScales`.
    """
    corr = unc["correlation"]
    names = list(corr["names"])
    chol = np.linalg.cholesky(copula_matrix(corr["kind"], corr["matrix"], correlation_marginals(unc)))
    e = jax.random.normal(key, (len(names),), F64)
    # z = chol·e as scalar products summed in a fixed order, not a batched matvec, whose summation
    # order (hence last bits) would depend on the batch size
    z = [sum((float(chol[i, j]) * e[j] for j in range(i + 1) if chol[i, j] != 0), jnp.zeros((), F64))
         for i in range(len(names))]  # fmt: skip
    out = {}
    for i, name in enumerate(names):
        if name == "payload":
            lo, hi = unc["payload"]
            out["payload"] = sc.payload * (lo + (hi - lo) * ndtr(z[i]))
        else:
            out[f"param_{name}"] = param_of_score(unc["params"][name], getattr(nominal, name), z[i], sc.params)
    return out


def dependent_names(unc: Mapping) -> tuple[str, ...]:
    """The inputs named in ``[uncertainty.correlation]`` (empty without one)."""
    corr = unc.get("correlation")
    return tuple(corr["names"]) if corr else ()


__all__ = ["copula_draws", "dependent_names", "draw_param", "param_of_score"]
