"""Numerical stand-ins for highway-env's arithmetic that must give its values exactly."""

from __future__ import annotations

import jax
import numpy as np

from jaxmerge import road


def test_wrap_to_pi_is_numpys_remainder_bit_for_bit_on_the_headings_range():
    """`road.wrap_to_pi` replaces XLA's remainder by a conditional add or subtract of 2 pi on
    x + pi in [-2 pi, 4 pi); there it must equal numpy's floored remainder exactly (float32,
    this process), and beyond it up to rounding."""
    rng = np.random.default_rng(0)
    edges = np.array([-3 * np.pi, -np.pi, 0.0, -0.0, np.pi, 2 * np.pi, -2 * np.pi])
    inside = np.concatenate([rng.uniform(-3 * np.pi, 3 * np.pi, 200_000), edges])
    inside = inside.astype(np.float32)
    inside = inside[(inside + np.float32(np.pi) >= np.float32(-2 * np.pi))
                    & (inside + np.float32(np.pi) < np.float32(4 * np.pi))]
    outside = rng.uniform(3 * np.pi, 60.0, 10_000).astype(np.float32) * rng.choice([-1, 1],
                                                                                  10_000)

    def reference(x):
        return np.remainder(x + np.float32(np.pi), np.float32(2 * np.pi)) - np.float32(np.pi)

    wrap = jax.jit(road.wrap_to_pi)
    np.testing.assert_array_equal(np.asarray(wrap(inside)), reference(inside))
    # Beyond: floor division, a few ulps of 60 rad apart.
    np.testing.assert_allclose(np.asarray(wrap(outside)), reference(outside), rtol=0, atol=2e-5)
