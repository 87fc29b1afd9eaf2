"""Fusion boundaries for XLA's CPU backend: compute a value once for all its consumers.

XLA fuses a cheap-looking elementwise producer into every fusion that consumes it, so a value
read by many consumers is recomputed in each of them: measured on the sub-step, `cos(heading)`
was evaluated 12 times per vehicle, once per object field and slot that read it, and the
lane decisions of the humans (a chain of ~1,700 operations) 7 times, once in each reader of
the target lanes. `jax.lax.optimization_barrier` does not stop
this on the CPU backend (XLA removes the barriers before it fuses). A matrix product does:
XLA never fuses a dot into an elementwise consumer, so the dot's operand and result are each
computed once and stored.

`materialize` multiplies by the identity matrix: exact for finite values (x * 1 + 0 * y = x,
with -0 turned into +0), at the cost of a (batch, n) x (n, n) product, n <= 21 here. It is not
exact for inf or nan (0 * inf = nan contaminates the row), so it takes finite values only.

The product costs 2n operations per element, too many for a wide array (the collision tests'
P = 136 pairs at 16 vehicles). `divide_by_one` is the boundary for those: XLA does not copy a
division, an operation it counts as expensive, into several consumers, so the division and
what it reads are evaluated once. It is exact for every value (x / 1 = x). Measured where it
is used (`collision.pair_tests`): it halves the sub-step's cost at 9-15 vehicles and costs
about 5 % at 6-8, where XLA does not duplicate the tests in the first place.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def materialize(x):
    """The values of x (..., n), computed once: a fusion boundary for XLA.

    Args:
        x: finite floats, or integers of magnitude below 2**24 (passed through float32,
            which holds them exactly).
    """
    if jnp.issubdtype(x.dtype, jnp.integer):
        return materialize(x.astype(jnp.float32)).astype(x.dtype)
    identity = jnp.eye(x.shape[-1], dtype=x.dtype)
    return jnp.matmul(x, identity, precision=jax.lax.Precision.HIGHEST)


def divide_by_one(x, like):
    """x (any shape) divided by a 1 that XLA cannot fold away (computed from `like`, a float
    scalar, with a comparison that nan would fail): a fusion boundary for wide arrays."""
    one = jnp.where(like == like, 1.0, 2.0).astype(x.dtype)
    return x / one
