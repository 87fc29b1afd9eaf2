"""The highway-env multi-agent reference through its gymnasium id and `MultiAgentWrapper`."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from highway_env.envs.common.abstract import MultiAgentWrapper

import jaxmerge  # noqa: F401 (registers the ids)
from jaxmerge import scenario as sc
from jaxmerge.layout import LAYOUTS


def test_gymnasium_id_and_multi_agent_wrapper():
    env = MultiAgentWrapper(gym.make("jaxmerge/MultiAgentMerge-highway-v0",
                                     layout="one_by_three"))
    obs, info = env.reset(seed=0)
    layout = LAYOUTS["one_by_three"]
    assert len(obs) == layout.num_receivers
    assert all(o.shape == (layout.observed_vehicles, 10) and o.dtype == np.float32 for o in obs)
    assert len(info["avail_actions"]) == layout.num_receivers
    obs, reward, terminated, truncated, info = env.step((1, 1, 1))
    assert len(reward) == len(terminated) == layout.num_receivers
    assert reward == info["agents_rewards"] and len(info["sender_rewards"]) == 1
    assert env.unwrapped.controlled_vehicles == env.unwrapped.road.vehicles[:3]
    with pytest.raises(ValueError, match="meta-actions"):
        env.step((1, 1))
    env.close()


def test_episode_option_and_the_senders_rule():
    from jaxmerge.reference import MultiAgentMergeEnv

    layout = LAYOUTS["two_by_two"]
    episode = layout.nominal(("LANE_LEFT", "FASTER"), (220.0, 190.0), sharing=True)
    env = MultiAgentMergeEnv(layout)
    env.reset(options={"episode": episode})
    assert env.episode == episode
    fired = []
    for _ in range(sc.MAX_EPISODE_STEPS):
        _, _, terminated, truncated, info = env.step((sc.ACTION_ID["SLOWER"],) * 2)
        fired.append(info["sender_actions"])
        if terminated or truncated:
            break
    # Each sender fires its committed action once, at the first step past its trigger.
    assert sum(a[0] == sc.ACTION_ID["LANE_LEFT"] for a in fired) == 1
    assert sum(a[1] == sc.ACTION_ID["FASTER"] for a in fired) == 1
    env.close()
