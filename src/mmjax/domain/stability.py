"""The Lyapunov condition of the backstepping sliding-mode law, in one place.

With V2 = ½ z1² + ½ s², V̇2 = −zᵀ Q z − η|s| and
Q = [[c1 + h k², h k − ½], [h k − ½, h]]; Q is positive definite iff h > 0
and h (c1 + k) > 1/4. Config validation, sweep flags, tuning's
reparameterization and the reports all call these functions. They are plain
arithmetic, so they work on floats, NumPy arrays and traced JAX arrays alike.
"""

from __future__ import annotations

BOUND = 0.25  # h (c1 + k) must exceed this

EXPLANATION = (
    "V2 = ½z1² + ½s² decreases only if Q = [[c1 + h k², h k − ½], [h k − ½, h]] is "
    "positive definite, i.e. h > 0 and h (c1 + k) > 1/4"
)


def stability_margin(c1, k, h):
    """h (c1 + k) − 1/4 per channel: positive (with h > 0) iff the condition holds."""
    return h * (c1 + k) - BOUND


def boundary(name: str, c1, k, h):
    """The value of gain `name` (``"h"``, ``"c1"`` or ``"k"``) at which the margin is 0, the others fixed.

    h: 1/(4(c1 + k)); c1: 1/(4h) − k; k: 1/(4h) − c1 (may be negative: then any value > 0 is stable).
    """
    if name == "h":
        return BOUND / (c1 + k)
    if name == "c1":
        return BOUND / h - k
    if name == "k":
        return BOUND / h - c1
    raise ValueError(f"stability boundary: {name!r} is not one of 'h', 'c1', 'k'")


def first_violation(c1, k, h) -> int | None:
    """Index of the first channel (lists of floats) where the condition fails, or None."""
    for i, (a, b, c) in enumerate(zip(c1, k, h, strict=True)):
        if not stability_margin(a, b, c) > 0:
            return i
    return None
