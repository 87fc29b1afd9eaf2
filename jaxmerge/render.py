"""Pictures of the merge road with matplotlib: the road, one state, and an episode.

    from jaxmerge import render
    fig, ax = render.new_figure()                           # axes in metres, y down
    render.draw_state(ax, *render.from_jax_state(state))    # road + vehicles
    render.draw_episode(ax, positions, headings, crashed)   # the last state, the past faded
    fig.savefig("state.png")                                # exactly fig's pixel size
    image = render.episode_image(positions, headings, crashed)   # (H, W, 3) uint8

Every function takes numpy arrays, so one state of the JAX simulator (`from_jax_state`, also
for states stacked along a leading time axis) and the highway-env reference's vehicles
(`from_highway_env`) are drawn alike: positions (..., 6, 2) in m, headings (..., 6) in rad,
crashed (..., 6) bool, in vehicle slot order (AV 1, AV 2, four humans).

The look follows highway-env's renderer (`road/graphics.py`, `vehicle/graphics.py`): lane
lines of `MergeEnv._make_road`'s line types, vehicles as 5 m x 2 m rectangles along their
heading in `VehicleGraphics`' colours (AV 1 green, AV 2 yellow, humans blue, a crashed vehicle
red), and the episode's past positions as faded copies, as `show_trajectories` draws them (the
paper's Figure 2: "snapshots at merge with visible past trajectories"). The merge lane is
tinted (the merge zone, 230-310 m) and the obstacle at its end drawn as a black square.

Figures are plain `matplotlib.figure.Figure`s drawn by the Agg canvas: no pyplot state, no
window, whatever the backend. `new_figure`'s axes fill the figure, at `pixels_per_metre`, so
that a world point's pixel is known (`ax.transData`) and a saved PNG has a known size.
`scripts/figure2.py` makes the paper's Figure 2 of trained policies with `figure2`.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection, PolyCollection
from matplotlib.figure import Figure
from matplotlib.patches import Polygon, Rectangle

from jaxmerge import scenario as sc

VEHICLE_LENGTH = 5.0  # m, highway-env `Vehicle.LENGTH` (as `jaxmerge.kinematics`)
VEHICLE_WIDTH = 2.0  # m, `Vehicle.WIDTH`
OBSTACLE_SIZE = 2.0  # m, `RoadObject.LENGTH` = `WIDTH` (as `jaxmerge.collision`)

# highway-env's `VehicleGraphics` colours (RGB 0-255), per vehicle slot, and for a crash.
GREEN, YELLOW, BLUE, RED = (50, 200, 0), (200, 200, 0), (100, 200, 255), (255, 100, 100)
SLOT_COLOURS = (GREEN, YELLOW) + (BLUE,) * sc.NUM_HUMANS
ROAD_COLOUR = (100, 100, 100)  # `WorldSurface.GREY`
MERGE_ZONE_COLOUR = (150, 130, 90)  # the merge lane b-c 2, tinted (not in highway-env)
LINE_COLOUR = (255, 255, 255)
BACKGROUND = (255, 255, 255)
OBSTACLE_COLOUR = (0, 0, 0)

# (left, right) line of each lane, left = the side at lateral -width/2 (up on screen):
# `MergeEnv._make_road`'s line types; None = no line.
_LINE_TYPES = {
    ("a", "b", 0): ("continuous", "striped"), ("a", "b", 1): (None, "continuous"),
    ("b", "c", 0): ("continuous", "striped"), ("b", "c", 1): (None, "striped"),
    ("c", "d", 0): ("continuous", "striped"), ("c", "d", 1): (None, "continuous"),
    ("j", "k", 0): ("continuous", "continuous"), ("k", "b", 0): ("continuous", "continuous"),
    ("b", "c", 2): (None, "continuous"),
}
STRIPE_LENGTH = 3.0  # m, `LaneGraphics.STRIPE_LENGTH`
STRIPE_SPACING = 4.33  # m from one stripe's start to the next's, `LaneGraphics.STRIPE_SPACING`
MERGE_LANE = ("b", "c", 2)  # the lane of the merge zone

ROAD_XLIM = (0.0, sum(sc.SECTION_ENDS))  # m
ROAD_YLIM = (-4.0, sc.RAMP_Y + sc.LANE_WIDTH)  # m, the highway's top edge to the ramp's, padded
PAST_ALPHA = (0.15, 0.5)  # opacity of the oldest and of the newest past position


def _rgb(colour: Sequence[int]) -> tuple[float, ...]:
    return tuple(c / 255 for c in colour)


# ------------------------------------------------------------------------------ inputs
def from_jax_state(state) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(position (..., 6, 2) m, heading (..., 6) rad, crashed (..., 6)) of a JAX `EnvState`
    (one, or stacked along leading axes, e.g. the states of a `lax.scan`)."""
    v = state.vehicles
    return np.asarray(v.position), np.asarray(v.heading), np.asarray(v.crashed)


def from_highway_env(env) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The same arrays from a highway-env env's `road.vehicles` (e.g. `IntentMergeEnv`)."""
    vehicles = env.unwrapped.road.vehicles
    return (np.array([v.position for v in vehicles], np.float64),
            np.array([v.heading for v in vehicles], np.float64),
            np.array([v.crashed for v in vehicles], bool))


def vehicle_corners(position, heading, length: float = VEHICLE_LENGTH,
                    width: float = VEHICLE_WIDTH) -> np.ndarray:
    """(..., 4, 2) corners (m) of rectangles centred at position (..., 2), along heading (...)."""
    position, heading = np.asarray(position, np.float64), np.asarray(heading, np.float64)
    local = np.array([[1, 1], [1, -1], [-1, -1], [-1, 1]]) * [length / 2, width / 2]  # (4, 2)
    cos, sin = np.cos(heading)[..., None], np.sin(heading)[..., None]
    x = position[..., None, 0] + cos * local[:, 0] - sin * local[:, 1]
    y = position[..., None, 1] + sin * local[:, 0] + cos * local[:, 1]
    return np.stack([x, y], axis=-1)


def layout_colours(layout) -> tuple[tuple[int, int, int], ...]:
    """The slot colours of a `jaxmerge.layout.Layout`'s vehicles (`road.vehicles` order):
    receivers green, senders yellow, humans blue, as the paper's AV 1, AV 2 and humans."""
    return ((GREEN,) * layout.num_receivers + (YELLOW,) * layout.num_senders
            + (BLUE,) * layout.num_humans)


def _colours(crashed: np.ndarray, alpha: float,
             slot_colours: Sequence[Sequence[int]] = SLOT_COLOURS) -> np.ndarray:
    """(..., N, 4) RGBA per vehicle: its slot's colour (`slot_colours`, N of them; the
    paper's six by default), red when crashed (`get_color`)."""
    slot = np.array([_rgb(c) for c in slot_colours])
    rgb = np.where(crashed[..., None], np.array(_rgb(RED)), slot)
    return np.concatenate([rgb, np.full(rgb.shape[:-1] + (1,), alpha)], axis=-1)


# ------------------------------------------------------------------------------ figures
def new_figure(xlim: tuple[float, float] = ROAD_XLIM, ylim: tuple[float, float] = ROAD_YLIM,
               pixels_per_metre: float = 4.0, dpi: int = 100) -> tuple[Figure, Axes]:
    """A figure whose one axes, without frame or ticks, fills it: x in xlim (m) left to right,
    y in ylim (m) top to bottom (as highway-env draws it), at about `pixels_per_metre`.

    The figure is round(width m * pixels_per_metre) x round(height m * pixels_per_metre)
    pixels, the size of its saved PNG."""
    width = round((xlim[1] - xlim[0]) * pixels_per_metre)
    height = round((ylim[1] - ylim[0]) * pixels_per_metre)
    fig = Figure(figsize=(width / dpi, height / dpi), dpi=dpi, facecolor=_rgb(BACKGROUND))
    FigureCanvasAgg(fig)
    ax = fig.add_axes((0.0, 0.0, 1.0, 1.0))
    _frame(ax, xlim, ylim)
    return fig, ax


def _frame(ax, xlim, ylim) -> None:
    ax.set_xlim(*xlim)
    ax.set_ylim(ylim[1], ylim[0])  # y grows downwards, as on highway-env's screen
    ax.set_axis_off()


def to_image(fig: Figure) -> np.ndarray:
    """(H, W, 3) uint8 RGB of the drawn figure."""
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    return np.array(canvas.buffer_rgba())[..., :3]


def _edge(lane: int, s: np.ndarray, side: int) -> np.ndarray:
    """(len(s), 2) points (m) of a lane's left (side -1) or right (+1) edge at s (m)."""
    return np.array([sc.lane_position(lane, t, side * sc.LANE_WIDTH / 2) for t in s])


def draw_road(ax) -> None:
    """The nine lanes' surfaces and lines, the merge zone tinted, and the obstacle."""
    lines = []
    for lane, spec in enumerate(sc.LANES):
        s = np.linspace(0.0, spec.length, 200 if spec.sine else 2)
        left, right = _edge(lane, s, -1), _edge(lane, s, 1)
        colour = MERGE_ZONE_COLOUR if spec.index == MERGE_LANE else ROAD_COLOUR
        ax.add_patch(Polygon(np.concatenate([left, right[::-1]]), closed=True, linewidth=0,
                             facecolor=_rgb(colour), zorder=0))
        for side, kind in zip((-1, 1), _LINE_TYPES[spec.index], strict=True):
            if kind == "continuous":
                lines.append(_edge(lane, s, side))
            elif kind == "striped":
                lines += [_edge(lane, np.array([a, min(a + STRIPE_LENGTH, spec.length)]), side)
                          for a in np.arange(0.0, spec.length, STRIPE_SPACING)]
    ax.add_collection(LineCollection(lines, colors=[_rgb(LINE_COLOUR)], linewidths=0.8,
                                     zorder=1))
    x, y = sc.OBSTACLE_POSITION
    ax.add_patch(Rectangle((x - OBSTACLE_SIZE / 2, y - OBSTACLE_SIZE / 2), OBSTACLE_SIZE,
                           OBSTACLE_SIZE, facecolor=_rgb(OBSTACLE_COLOUR), zorder=2))


def draw_vehicles(ax, position, heading, crashed=None, alpha: float = 1.0,
                  zorder: float = 4, slot_colours=SLOT_COLOURS) -> None:
    """Rectangles of the vehicles: position (..., 6, 2) m, heading (..., 6) rad, crashed
    (..., 6) bool (None: none); leading axes (e.g. time) draw several states at once."""
    position = np.asarray(position, np.float64)
    heading = np.asarray(heading, np.float64)
    crashed = np.zeros(heading.shape, bool) if crashed is None else np.asarray(crashed, bool)
    corners = vehicle_corners(position, heading).reshape(-1, 4, 2)
    colours = _colours(crashed, alpha, slot_colours).reshape(-1, 4)
    edges = np.concatenate([np.zeros((len(colours), 3)), colours[:, 3:]], axis=-1)
    ax.add_collection(PolyCollection(corners, facecolors=colours, edgecolors=edges,
                                     linewidths=0.5, zorder=zorder))


def draw_state(ax, position, heading, crashed=None) -> None:
    """The road and one state's vehicles (position (6, 2) m, heading (6,) rad, crashed (6,))."""
    draw_road(ax)
    draw_vehicles(ax, position, heading, crashed)


def draw_episode(ax, positions, headings, crashed=None, slot_colours=SLOT_COLOURS) -> None:
    """The road, the last of T states at full opacity, the T - 1 before it faded (older ones
    fainter) and each vehicle's path through its centres.

    Args:
        positions: (T, N, 2) m; headings: (T, N) rad; crashed: (T, N) bool or None.
        slot_colours: N RGB colours, one per vehicle slot (the paper's six by default;
            `layout_colours` for a layout).
    """
    positions = np.asarray(positions, np.float64)
    headings = np.asarray(headings, np.float64)
    crashed = np.zeros(headings.shape, bool) if crashed is None else np.asarray(crashed, bool)
    draw_road(ax)
    past = len(positions) - 1
    for t, alpha in enumerate(np.linspace(*PAST_ALPHA, past)):
        draw_vehicles(ax, positions[t], headings[t], crashed[t], alpha=float(alpha), zorder=3,
                      slot_colours=slot_colours)
    if past:
        paths = np.swapaxes(positions, 0, 1)  # (6, T, 2)
        path_colours = _colours(np.zeros(len(slot_colours), bool), 0.8, slot_colours)
        ax.add_collection(LineCollection(paths, colors=path_colours, linewidths=0.8, zorder=3.5))
    draw_vehicles(ax, positions[-1], headings[-1], crashed[-1], slot_colours=slot_colours)


def episode_image(positions, headings, crashed=None, pixels_per_metre: float = 2.6) -> np.ndarray:
    """(H, W, 3) uint8 picture of an episode on the whole road (the adapters' `render`; 2.6
    pixels per metre is the reference's `scaling`)."""
    fig, ax = new_figure(pixels_per_metre=pixels_per_metre)
    draw_episode(ax, positions, headings, crashed)
    return to_image(fig)


def figure2(panels: Sequence[Sequence[dict]], xlim: tuple[float, float] = (120.0, 380.0),
            panel_width: float = 8.0) -> Figure:
    """The paper's Figure 2 layout: a grid of episodes, e.g. one row per intent and one column
    per scenario.

    Args:
        panels: rows (all of the same length) of panels, each {"title": str, "positions":
            (T, N, 2) m, "headings": (T, N) rad, "crashed": (T, N) bool, optionally
            "slot_colours" (N RGB; the paper's six by default)}: an episode up to
            its snapshot.
        xlim: the road's x range shown (m).
        panel_width: inches per panel.
    """
    rows, cols = len(panels), len(panels[0])
    height = panel_width * (ROAD_YLIM[1] - ROAD_YLIM[0]) / (xlim[1] - xlim[0])  # inches
    fig = Figure(figsize=(cols * panel_width, rows * (height + 0.4)), dpi=130,
                 facecolor=_rgb(BACKGROUND), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, cols, squeeze=False)
    for row, row_axes in zip(panels, axes, strict=True):
        for panel, ax in zip(row, row_axes, strict=True):
            draw_episode(ax, panel["positions"], panel["headings"], panel["crashed"],
                         panel.get("slot_colours", SLOT_COLOURS))
            _frame(ax, xlim, ROAD_YLIM)
            ax.set_aspect("equal")  # metres alike on both axes: the rectangles keep their shape
            ax.set_title(panel["title"], fontsize=9)
    return fig
