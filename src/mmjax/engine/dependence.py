"""Dependent inputs and the marginals' JAX primitives, drawn per sample.

``[uncertainty.correlation]`` (`mmjax.config.dependence.Correlation`) correlates drawn scalars
(parameters, the payload) through a Gaussian copula, per sample: from the sample's own key
(the ``copula`` family of `mmjax.engine.sampling`), z = L·N(0, I) with L the Cholesky factor of
the copula's matrix R, u = Φ(z), and each named input x = F⁻¹(u) through its own marginal
(`mmjax.config.marginals.Marginal.of_score`: uniform, truncated normal, lognormal, beta, triangular,
data; the payload's uniform range). Each marginal is kept exactly; a requested rank (Spearman)
correlation ρ_s is met in distribution: R = 2 sin(π ρ_s / 6) between continuous marginals (exact for a
Gaussian copula), and where a ``data`` marginal's ties lower the rank correlation, the R that gives ρ_s
with them (`mmjax.config.dependence.copula_matrix`; one out of the ties' reach is refused at validation).

Iman–Conover is not used: it rearranges a whole batch of draws to reach the target ranks, so
sample i would depend on the other samples drawn with it (the batch size, the chunking), and
sample i must depend on (seed, i) alone. Inputs not named in the correlation keep their
independent draws bit for bit.

`JAX_OPS` is what the config's marginals draw with (`mmjax.config.marginals.Ops`); `draw_param` and
`param_of_score` apply a marginal with it. The uncertainty scale s (`UncertaintyScales.params`) multiplies
rel, and scales a data value geometrically around the nominal, nominal·(x / nominal)^s.
"""

from __future__ import annotations

import types

import jax
import jax.numpy as jnp
from jax.scipy.special import ndtr

from mmjax.config.marginals import Marginal
from mmjax.config.sections import Uncertainty
from mmjax.core.marginals import beta_ppf, empirical_ppf, triangular_ppf, truncated_normal_ppf

F64 = jnp.float64

# the primitives of `mmjax.config.marginals.Ops`, on float64 scalars
JAX_OPS = types.SimpleNamespace(
    uniform=lambda key, lo, hi: jax.random.uniform(key, (), F64, lo, hi),
    normal=lambda key: jax.random.normal(key, (), F64),
    truncated_normal=lambda key, lo, hi: jax.random.truncated_normal(key, lo, hi, (), F64),
    beta=lambda key, a, b: jax.random.beta(key, a, b, (), F64),
    randint=lambda key, n: jax.random.randint(key, (), 0, n),
    array=lambda values: jnp.asarray(values, F64),
    exp=jnp.exp,
    log=jnp.log,
    where=jnp.where,
    ndtr=ndtr,
    beta_ppf=beta_ppf,
    triangular_ppf=triangular_ppf,
    truncated_normal_ppf=truncated_normal_ppf,
    empirical_ppf=empirical_ppf,
)


def draw_param(marginal: Marginal, nominal, key, s):
    """An independent draw (scalar) of a parameter of `marginal` around `nominal`, scale s."""
    return marginal.draw(JAX_OPS, key, nominal, s)


def param_of_score(marginal: Marginal, nominal, z, s):
    """The parameter value whose marginal quantile is Φ(z), for a standard-normal score z (scalar)."""
    return marginal.of_score(JAX_OPS, nominal, z, s)


def copula_draws(unc: Uncertainty, nominal, key, sc) -> dict:
    """The correlated inputs of one sample, draw name (``param_<name>``, ``payload``) -> value.

    unc: the resolved `Uncertainty` with a correlation; nominal: the nominal parameters;
    key: the sample's copula key; sc: `UncertaintyScales`.
    """
    corr = unc.correlation
    chol = corr.cholesky
    k = len(corr.names)
    e = jax.random.normal(key, (k,), F64)
    # z = chol·e as scalar products summed in a fixed order, not a batched matvec, whose summation
    # order (hence last bits) would depend on the batch size
    z = [sum((float(chol[i, j]) * e[j] for j in range(i + 1) if chol[i, j] != 0), jnp.zeros((), F64)) for i in range(k)]
    out = {}
    for i, (name, draw, marginal) in enumerate(zip(corr.names, corr.draws, corr.marginals, strict=True)):
        if name == "payload":
            out[draw] = param_of_score(marginal, 0.0, z[i], sc.payload)
        else:
            out[draw] = param_of_score(marginal, getattr(nominal, name), z[i], sc.params)
    return out


def dependent_names(unc: Uncertainty) -> tuple[str, ...]:
    """The inputs named in ``[uncertainty.correlation]`` (empty without one)."""
    return unc.correlation.names if unc.correlation else ()


__all__ = ["JAX_OPS", "copula_draws", "dependent_names", "draw_param", "param_of_score"]
