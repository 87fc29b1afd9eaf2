"""Host-side checks of what a user hands the adapters (`gym_adapter`, `pettingzoo_env`,
`jaxmarl_env`): actions, seeds and flags. A refusal is a one-line `ValueError` naming the
field, the value and the rule.

Actions are highway-env's meta-actions, integers 0..4 (`scenario.ACTIONS`): Python or numpy
integers of any integer dtype (a numpy or JAX array of the expected shape too). Bools are
refused although Python counts them as ints (an action True is a mistake, not LANE_RIGHT), and
so are floats even when whole (2.0: gymnasium's `Discrete` holds integers), NaN, None and
strings.
"""

from __future__ import annotations

import numpy as np

from jaxmerge import scenario as sc

NUM_ACTIONS = len(sc.ACTIONS)
ACTION_RULE = f"in 0..{NUM_ACTIONS - 1} (" + ", ".join(
    f"{i} {name}" for i, name in enumerate(sc.ACTIONS)) + ")"
# `jax.random.key` keeps a seed's low 32 bits (without jax_enable_x64, the default): 2**32 gives
# seed 0's key, -1 seed 2**32 - 1's, and from 2**63 it overflows. A seed of an adapter that
# keys JAX with it is therefore an int in 0..JAX_SEED_LIMIT - 1.
JAX_SEED_LIMIT = 2**32


def _shown(value) -> str:
    """A value in one line: an array by its dtype and shape (its repr spans lines)."""
    if getattr(value, "ndim", 0):
        return f"an array of {value.dtype} of shape {tuple(value.shape)}"
    return repr(value)


def check_actions(actions, shape: tuple[int, ...] = (), field: str = "action") -> np.ndarray:
    """`actions` as an int32 array of `shape`, or a one-line ValueError naming `field`.

    Args:
        actions: one meta-action (`shape` ()) or an array of them (module docstring).
        shape: the shape wanted: () for one agent's or one env's action, (num_envs,) ...
        field: the name the message gives the input ("action", "actions['receiver_0']").
    """
    wanted = ("an integer meta-action " if shape == ()
              else f"an integer array of shape {shape}, meta-actions ") + ACTION_RULE
    try:
        array = np.asarray(actions)
    except (TypeError, ValueError):  # a ragged list, an object numpy cannot hold
        array = np.asarray(None)
    if array.shape != shape or not np.issubdtype(array.dtype, np.integer):
        raise ValueError(f"{field} must be {wanted}, got {_shown(actions)}")
    outside = (array < 0) | (array >= NUM_ACTIONS)
    if outside.any():
        first = tuple(int(i) for i in np.argwhere(outside)[0])  # () for one action
        got = (f"{field}{''.join(f'[{i}]' for i in first)} = {array[first]}" if shape
               else _shown(actions))
        raise ValueError(f"{field} must be {wanted}, got {got}")
    return array.astype(np.int32)


def check_seed(seed, limit: int | None = JAX_SEED_LIMIT, field: str = "seed") -> int | None:
    """`seed` as a Python int (or None), or a one-line ValueError.

    Args:
        seed: None (unseeded) or an integer (Python's or numpy's; not a bool).
        limit: seeds must be below it: `JAX_SEED_LIMIT` where the seed makes a
            `jax.random.key`; None where numpy takes it (any int >= 0).
    """
    if seed is None:
        return None
    if isinstance(seed, np.integer):
        seed = int(seed)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0 or (
            limit is not None and seed >= limit):
        rule = ("an int >= 0" if limit is None else
                f"an int in 0..{limit - 1} (jax.random.key keeps 32 bits of a seed)")
        raise ValueError(f"{field} must be None or {rule}, got {_shown(seed)}")
    return seed


def check_flag(value, field: str):
    """`value` if it is a bool (Python's, numpy's, or a 0-d JAX array of bool, traced ones
    too: returned as it is), else a one-line ValueError: a truthy string such as "no" is not
    taken for True, nor 1 or None for a flag."""
    if isinstance(value, bool | np.bool_) or (getattr(value, "shape", None) == ()
                                              and getattr(value, "dtype", None) == np.dtype(bool)):
        return value
    raise ValueError(f"{field} must be a bool (True or False), got {_shown(value)}")
