"""AV 1's reward and AV 2's, one function each for both simulators.

The paper's reward r = r^s + r^l + r^c + r^m, with r^m = r^q + r^f + r^r + r^e paid once, at the
policy step of the merge. The project's decisions (docs/scenario.md): r^s uses AV 1's speed
at the end of the policy step, unclipped; r^l when AV 1 is on highway lane 1 (any edge); r^c
when AV 1 is crashed; the merge is the first policy step at whose end AV 1 is on a highway
lane, t_m the number of policy steps so far; gaps are along-lane distances between centres to
AV 1's neighbours on its lane, floored at 0.1 m; no neighbour, no gap term.

AV 2's reward (`sender_reward_terms`, a decision made for the sender choosing its intent;
`scenario.SenderRewardCoefficients`): r2 = r2^s + r2^c per policy step, highway-env's
`HighwayEnv._rewards` speed and collision terms on the receiver's scale.

`reward_terms` and `sender_reward_terms` take the array module (`numpy` or `jax.numpy`) first,
so both simulators share the arithmetic; each simulator only extracts the inputs from its own
state.
"""

from __future__ import annotations

from jaxmerge.scenario import REWARD, SENDER_REWARD, RewardCoefficients, SenderRewardCoefficients

TERM_NAMES = ("speed", "right_lane", "collision", "quick_merge", "front_gap", "rear_gap",
              "merge_speed")
SENDER_TERM_NAMES = ("speed", "collision")


def reward_terms(xp, speed, on_right_lane, crashed, merged_now, merge_step, has_front, front_gap,
                 has_rear, rear_gap, rear_speed, coeffs: RewardCoefficients = REWARD):
    """Each term of the reward for one policy step (broadcasts over leading batch axes).

    Args:
        xp: `numpy` or `jax.numpy`.
        speed: AV 1's speed at the end of the step (m/s).
        on_right_lane: AV 1 is on highway lane 1 (bool).
        crashed: AV 1 is crashed (bool).
        merged_now: this step is the merge step (bool).
        merge_step: t_m, the number of policy steps so far (>= 1) (int).
        has_front, has_rear: AV 1 has a front / rear neighbour on its lane (bool).
        front_gap, rear_gap: along-lane distance from AV 1 to it (m; any value when absent).
        rear_speed: the rear neighbour's speed (m/s; any value when absent).

    Returns:
        dict from `TERM_NAMES` to arrays; their sum is the reward. The merge terms are zero
        unless `merged_now`.
    """
    c = coeffs
    speed = xp.asarray(speed)
    safe_step = xp.maximum(xp.asarray(merge_step), 1)
    headway_front = c.time_headway * xp.maximum(speed, c.min_speed)
    headway_rear = c.time_headway * xp.maximum(xp.where(has_rear, rear_speed, 1.0), c.min_speed)
    gap_front = xp.maximum(xp.where(has_front, front_gap, 1.0), c.min_gap)
    gap_rear = xp.maximum(xp.where(has_rear, rear_gap, 1.0), c.min_gap)
    front_term = c.front_gap * xp.minimum(xp.log(gap_front / headway_front), 0.0)
    rear_term = c.rear_gap * xp.minimum(xp.log(gap_rear / headway_rear), 0.0)
    zero = xp.zeros_like(speed)
    return {
        "speed": c.speed * (speed - c.v_min) / (c.v_max - c.v_min),
        "right_lane": xp.where(on_right_lane, c.right_lane, zero),
        "collision": xp.where(crashed, c.collision, zero),
        "quick_merge": xp.where(merged_now, c.quick_merge / safe_step, zero),
        "front_gap": xp.where(merged_now & has_front, front_term, zero),
        "rear_gap": xp.where(merged_now & has_rear, rear_term, zero),
        "merge_speed": xp.where(merged_now,
                                c.merge_speed * xp.abs(c.v_target - speed) / c.v_target, zero),
    }


def sender_reward_terms(xp, speed, crashed, coeffs: SenderRewardCoefficients = SENDER_REWARD):
    """Each term of AV 2's reward for one policy step (broadcasts over leading batch axes).

    highway-env's `HighwayEnv._rewards` terms, weighted as its `_reward` weighs them (the sum
    of coefficient x term; no `normalize_reward`, no `on_road_reward` factor: AV 2 never
    leaves the road):
    speed = coeffs.speed * clip(lmap(v, [v_min, v_max], [0, 1]), 0, 1) (`high_speed_reward`;
    `utils.lmap`'s arithmetic, (v - v_min) * (1 - 0) / (v_max - v_min)), and
    collision = coeffs.collision where crashed (`collision_reward`).

    Args:
        xp: `numpy` or `jax.numpy`.
        speed: (...) AV 2's speed at the end of the step (m/s).
        crashed: (...) bool, AV 2 is crashed at the end of the step.
        coeffs: the coefficients (`scenario.SENDER_REWARD`).

    Returns:
        dict from `SENDER_TERM_NAMES` to (...) arrays (reward units, speed's dtype); their sum
        is AV 2's reward, in [collision, speed] (-5 to 0.275 per step by default).
    """
    c = coeffs
    speed = xp.asarray(speed)
    scaled = (speed - c.v_min) / (c.v_max - c.v_min)  # utils.lmap(v, [v_min, v_max], [0, 1])
    zero = xp.zeros_like(speed)
    return {
        "speed": c.speed * xp.clip(scaled, 0.0, 1.0),
        "collision": xp.where(crashed, c.collision, zero),
    }
