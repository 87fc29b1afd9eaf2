"""`jaxmerge.layout`: the shipped layouts, the paper's equal to `scenario.py`, one-line errors."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from jaxmerge import scenario as sc
from jaxmerge.layout import LAYOUTS, PAPER, Layout, Sender, Start


def test_paper_layout_is_the_scenario():
    assert PAPER.num_receivers == 1 and PAPER.num_senders == 1
    assert PAPER.num_humans == sc.NUM_HUMANS and PAPER.num_vehicles == sc.NUM_VEHICLES
    nominal = sc.Scenario.nominal("SLOWER", 190.0)
    episode = PAPER.nominal(("SLOWER",), (190.0,))
    assert episode.scenario() == nominal
    assert PAPER.target_speeds == (sc.AV1_TARGET_SPEEDS, sc.AV2_TARGET_SPEEDS)
    assert PAPER.senders[0].intents == sc.INTENTS
    assert {name: PAPER.senders[0].triggers(name) for name in sc.INTENTS} == sc.TRIGGERS


@pytest.mark.parametrize("seed", [0, 1, 17])
def test_paper_sample_draws_what_scenario_sample_draws(seed):
    """Same generator, same draws: the reference's episodes of PAPER are Scenario.sample's."""
    episode = PAPER.sample(np.random.default_rng(seed), sharing=False)
    assert episode.scenario() == sc.Scenario.sample(np.random.default_rng(seed), sharing=False)


def test_shipped_layouts_grow():
    counts = [(lay.num_receivers, lay.num_senders, lay.num_vehicles) for lay in LAYOUTS.values()]
    assert counts == [(1, 1, 6), (2, 2, 8), (3, 1, 12), (3, 2, 13), (6, 2, 16)]
    for name, layout in LAYOUTS.items():
        assert layout.name == name
        hash(layout)  # static: usable as a jit static argument


def test_sample_respects_allowed_intents_and_jitter():
    layout = LAYOUTS["two_by_two"]
    rng = np.random.default_rng(3)
    for _ in range(50):
        episode = layout.sample(rng)
        assert episode.intents[1] in ("IDLE", "FASTER")
        for start, s, v in zip(layout.starts, episode.longitudinal, episode.speeds,
                               strict=True):
            assert abs(s - start.s) <= start.s_jitter and abs(v - start.speed) <= (
                start.speed_jitter)


def _replace(layout, **changes):
    return dataclasses.replace(layout, **changes)


@pytest.mark.parametrize("make, field", [
    (lambda: {"receivers": ()}, "receivers"),
    (lambda: {"humans": ()}, "humans"),
    (lambda: {"humans": PAPER.humans + (Start("a-b-0", 72.0, 30.0),)}, "humans[4]"),
    (lambda: {"senders": (Sender(*sc.AV2_START, intent="BRAKE"),)}, "intent"),
    (lambda: {"senders": (Sender(*sc.AV2_START, intent="LANE_LEFT", trigger=600.0),)},
     "senders[0].trigger"),
    (lambda: {"senders": (Sender(*sc.AV2_START, intent="FASTER", trigger=20.0),)},
     "senders[0].trigger"),
    (lambda: {"receivers": (Start("j-k-0", 148.0, 20.0, s_jitter=5.0),)}, "receivers[0].s"),
    (lambda: {"observed_vehicles": 0}, "observed_vehicles"),
], ids=["no receivers", "no humans", "overlap", "unknown intent", "trigger off the road",
        "trigger behind", "start off the lane", "no observed rows"])
def test_bad_layouts_name_the_field(make, field):
    with pytest.raises(ValueError) as error:
        _replace(PAPER, **make())
    message = str(error.value)
    assert field in message and "\n" not in message


def test_bad_starts_and_senders():
    with pytest.raises(ValueError, match="lane"):
        Start("x-y-0", 10.0, 20.0)
    with pytest.raises(ValueError, match="unknown intent"):
        Sender("a-b-1", 30.0, 30.0, intent=("IDLE", "TELEPORT"))
    with pytest.raises(ValueError, match="trigger"):
        Sender("a-b-1", 30.0, 30.0, trigger=200.0)  # a trigger needs one fixed intent
    with pytest.raises(ValueError, match="receivers"):
        Layout("bad", receivers=Start("j-k-0", 45.0, 20.0), senders=(), humans=PAPER.humans)


def test_a_new_layout_in_a_few_lines():
    mine = Layout(
        name="mine",
        receivers=(Start("j-k-0", 45, 20), Start("j-k-0", 15, 20), Start("j-k-0", 75, 20)),
        senders=(Sender("a-b-1", 30, 30), Sender("a-b-0", 70, 30, intent="FASTER",
                                                 trigger=190)),
        humans=tuple(Start(lane, s, 30, 5, 1) for lane, s in
                     [("a-b-0", 5), ("a-b-1", 5), ("a-b-1", 145), ("b-c-0", 40),
                      ("c-d-0", 40), ("c-d-0", 110), ("c-d-1", 30), ("c-d-1", 100)]))
    assert mine.num_vehicles == 13
    episode = mine.sample(0)
    assert episode.intents[1] == "FASTER" and episode.triggers[1] == 190.0
