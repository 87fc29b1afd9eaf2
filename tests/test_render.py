"""`jaxmerge.render`: PNGs of a state and of an episode, read back pixel by pixel.

Each check reads the saved PNG at the pixel where the axes put a world point
(`ax.transData`, display y counted from the bottom): vehicles in their slot's colour (red when
crashed), faded past positions as the alpha blend of their colour over the road, the road,
the merge zone, the obstacle and the background where they are.
"""

from __future__ import annotations

import matplotlib.image
import numpy as np
import pytest
from highway_env.vehicle.graphics import VehicleGraphics

from jaxmerge import render
from jaxmerge import scenario as sc
from jaxmerge.gym_adapter import IntentMergeGymEnv
from jaxmerge.reference import IntentMergeEnv

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
PIXELS_PER_METRE = 4.0
SCENARIO = sc.Scenario.nominal("IDLE")


def read_png(path) -> np.ndarray:
    assert path.read_bytes()[:8] == PNG_SIGNATURE
    return np.round(matplotlib.image.imread(path)[..., :3] * 255).astype(int)


def drawn_png(path, draw, *args):
    """Draw with `draw(ax, *args)` on a `new_figure`, save the PNG at `path`, read it back.

    Returns (image (rows, columns, 3) int RGB, the axes)."""
    fig, ax = render.new_figure(pixels_per_metre=PIXELS_PER_METRE)
    draw(ax, *args)
    fig.savefig(path)
    return read_png(path), ax


def expected_size(xlim=render.ROAD_XLIM, ylim=render.ROAD_YLIM) -> tuple[int, int]:
    """(rows, columns) of `new_figure`'s PNG."""
    return (round((ylim[1] - ylim[0]) * PIXELS_PER_METRE),
            round((xlim[1] - xlim[0]) * PIXELS_PER_METRE))


def pixel(image: np.ndarray, ax, point) -> np.ndarray:
    """The RGB (0-255) at a world point (m)."""
    column, y = ax.transData.transform(np.asarray(point, float))
    return image[int(image.shape[0] - y), int(column)]


def assert_colour(found, expected, where, atol=3) -> None:
    assert np.all(np.abs(np.asarray(found) - np.asarray(expected)) <= atol), (
        f"{where}: found {tuple(found)}, expected {tuple(expected)}")


def nominal_start():
    env = IntentMergeGymEnv(scenario=SCENARIO)
    env.reset()
    return env


def test_state_png(tmp_path):
    position, heading, crashed = render.from_jax_state(nominal_start().state)
    image, ax = drawn_png(tmp_path / "state.png", render.draw_state, position, heading, crashed)
    assert image.shape[:2] == expected_size()
    for slot, colour in enumerate(render.SLOT_COLOURS):
        assert_colour(pixel(image, ax, position[slot]), colour, f"vehicle {slot}")
    # AV 1 on the ramp is drawn below the highway (y grows downwards, as highway-env draws).
    assert ax.transData.transform(position[0])[1] < ax.transData.transform(position[1])[1]
    assert_colour(pixel(image, ax, (100.0, 1.0)), render.ROAD_COLOUR, "highway lane 0")
    assert_colour(pixel(image, ax, (270.0, sc.MERGE_LANE_Y)), render.MERGE_ZONE_COLOUR,
                  "merge zone")
    assert_colour(pixel(image, ax, sc.OBSTACLE_POSITION), render.OBSTACLE_COLOUR, "obstacle")
    assert_colour(pixel(image, ax, (100.0, 9.0)), render.BACKGROUND, "between road and ramp")


def test_crashed_vehicles_are_red(tmp_path):
    position, heading, crashed = render.from_jax_state(nominal_start().state)
    crashed = crashed.copy()
    crashed[[0, 3]] = True
    image, ax = drawn_png(tmp_path / "crash.png", render.draw_state, position, heading, crashed)
    for slot in range(sc.NUM_VEHICLES):
        expected = render.RED if crashed[slot] else render.SLOT_COLOURS[slot]
        assert_colour(pixel(image, ax, position[slot]), expected, f"vehicle {slot}")


def test_episode_png_fades_the_past(tmp_path):
    """Five FASTER steps: the last state at full colour, the first as PAST_ALPHA[0] of AV 1's
    green over the road, the newest past one as PAST_ALPHA[1]."""
    env = nominal_start()
    frames = [render.from_jax_state(env.state)]
    for _ in range(5):
        env.step(sc.ACTION_ID["FASTER"])
        frames.append(render.from_jax_state(env.state))
    positions, headings, crashed = (np.stack(a) for a in zip(*frames, strict=True))
    image, ax = drawn_png(tmp_path / "episode.png", render.draw_episode, positions, headings,
                          crashed)
    assert image.shape[:2] == expected_size()
    for slot, colour in enumerate(render.SLOT_COLOURS):
        assert_colour(pixel(image, ax, positions[-1, slot]), colour, f"vehicle {slot} now")
    road, green = np.array(render.ROAD_COLOUR), np.array(render.GREEN)
    lateral = np.array([0.0, 0.6])  # m off the centre line, where the path is drawn
    for t, alpha in ((0, render.PAST_ALPHA[0]), (len(positions) - 2, render.PAST_ALPHA[1])):
        assert_colour(pixel(image, ax, positions[t, 0] + lateral), road + alpha * (green - road),
                      f"AV 1 at step {t}", atol=4)


def test_highway_env_vehicles_draw_alike():
    """The same arrays from either simulator, in highway-env's colours (the paper's Figure 1:
    AV 1 green, AV 2 yellow, humans blue)."""
    assert render.SLOT_COLOURS == ((VehicleGraphics.GREEN, VehicleGraphics.YELLOW)
                                   + (VehicleGraphics.BLUE,) * sc.NUM_HUMANS)
    assert render.RED == VehicleGraphics.RED
    reference = IntentMergeEnv(scenario=SCENARIO)
    reference.reset()
    ours = render.from_jax_state(nominal_start().state)
    theirs = render.from_highway_env(reference)
    for a, b in zip(ours, theirs, strict=True):
        assert a.shape == b.shape
        np.testing.assert_allclose(a, b, atol=1e-4)


def test_episode_image_and_figure2_layout():
    env = nominal_start()
    positions, headings, crashed = (a[None] for a in render.from_jax_state(env.state))
    image = render.episode_image(positions, headings, crashed, pixels_per_metre=2.6)
    assert image.dtype == np.uint8 and image.shape == (
        round((render.ROAD_YLIM[1] - render.ROAD_YLIM[0]) * 2.6),
        round((render.ROAD_XLIM[1] - render.ROAD_XLIM[0]) * 2.6), 3)
    panel = {"title": "t", "positions": positions, "headings": headings, "crashed": crashed}
    fig = render.figure2([[panel, panel]] * 3)
    assert len(fig.axes) == 6 and all(ax.get_title() == "t" for ax in fig.axes)
    with pytest.raises(ValueError):  # rows of different lengths
        render.figure2([[panel, panel], [panel]])


def test_a_layout_draws_with_its_own_slot_colours():
    from jaxmerge.layout import LAYOUTS

    layout = LAYOUTS["two_by_two"]
    colours = render.layout_colours(layout)
    assert colours == (render.GREEN,) * 2 + (render.YELLOW,) * 2 + (render.BLUE,) * 4
    n = layout.num_vehicles
    positions = np.stack([np.stack([np.linspace(100, 300, n) + 5 * t, np.zeros(n)], -1)
                          for t in range(3)])
    fig = render.figure2([[{"title": "x", "positions": positions, "headings": np.zeros((3, n)),
                            "crashed": np.zeros((3, n), bool), "slot_colours": colours}]])
    assert fig.get_axes()[0].get_title() == "x"
