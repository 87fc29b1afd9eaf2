"""The merge road as arrays: lane geometry and the road network's lookups.

Mirrors highway-env's `StraightLane`, `SineLane` (road/lane.py) and `RoadNetwork`
(road/road.py) for the nine lanes of `MergeEnv`, numbered as `scenario.LANE_INDICES`.

Every lane of this road runs along +x (direction (1, 0)), so a lane's local coordinates are
s = x - x0 and r = y - y0, exactly as highway-env's dot products evaluate them; only the sine
lane k-b adds amplitude * sin(pulsation * s + phase) to r. The network's discrete lookups
(next lane at a lane's end, side lanes, lanes searched for neighbours) depend only on the
lane, never on the position, on this road; they are tabulated here from highway-env's rules
and checked against highway-env itself in `parity_tests/test_road.py`.

Shapes: functions take positions (..., 2) in m and return (..., NUM_LANES) per-lane arrays.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxmerge import scenario as sc

NUM_LANES = sc.NUM_LANES
LANE_X0 = np.array([lane.x0 for lane in sc.LANES])  # (9,) m
LANE_Y0 = np.array([lane.y0 for lane in sc.LANES])  # (9,) m
LANE_LENGTH = np.array([lane.length for lane in sc.LANES])  # (9,) m
LANE_FORBIDDEN = np.array([lane.forbidden for lane in sc.LANES])  # (9,) bool
SINE_LANE = next(i for i, lane in enumerate(sc.LANES) if lane.sine)  # the k-b lane's id
IS_SINE = np.arange(NUM_LANES) == SINE_LANE
HALF_WIDTH = sc.LANE_WIDTH / 2  # m

# Road (from, to) of each lane, as an integer: lanes on the same road share it.
_ROADS = sorted({index[:2] for index in sc.LANE_INDICES})
LANE_ROAD = np.array([_ROADS.index(index[:2]) for index in sc.LANE_INDICES], dtype=np.int32)


def _lookup(index: tuple[str, str, int]) -> int:
    return sc.LANE_ID[index]


def _road_lanes(frm: str, to: str) -> list[int]:
    return [i for i, index in enumerate(sc.LANE_INDICES) if index[:2] == (frm, to)]


def _graph() -> dict[str, dict[str, list[int]]]:
    graph: dict[str, dict[str, list[int]]] = {}
    for frm, to, _ in sc.LANE_INDICES:
        graph.setdefault(frm, {}).setdefault(to, _road_lanes(frm, to))
    return graph


def _next_lane_table() -> np.ndarray:
    """`RoadNetwork.next_lane` without a route, for each lane (the lane itself at a dead end).

    Same lane count on the next road: same id. Otherwise the next road's lane closest to the
    projected position; on this road that lane has the same y as the current lane's end
    (or the nearest y), whatever the position, so it is a table.
    """
    graph = _graph()
    table = np.arange(NUM_LANES)
    for lane, (frm, to, lane_id) in enumerate(sc.LANE_INDICES):
        if to not in graph:
            continue
        (next_to, next_lanes), = graph[to].items()  # one next road per node on this road
        if len(next_lanes) == len(graph[frm][to]):
            table[lane] = next_lanes[lane_id]
        else:
            end_y = sc.lane_position(lane, sc.LANES[lane].length)[1]
            table[lane] = min(next_lanes, key=lambda n: abs(end_y - LANE_Y0[n]))
    return table


def _side_lanes_table() -> np.ndarray:
    """`RoadNetwork.side_lanes`: (9, 2) lanes left (id - 1) and right (id + 1), -1 if none."""
    graph = _graph()
    table = -np.ones((NUM_LANES, 2), dtype=np.int32)
    for lane, (frm, to, lane_id) in enumerate(sc.LANE_INDICES):
        road = graph[frm][to]
        if lane_id > 0:
            table[lane, 0] = road[lane_id - 1]
        if lane_id < len(road) - 1:
            table[lane, 1] = road[lane_id + 1]
    return table


def _clipped_side_table(step: int) -> np.ndarray:
    """The lane LANE_LEFT (step -1) / LANE_RIGHT (+1) aims at: the id clipped to the road."""
    graph = _graph()
    table = np.arange(NUM_LANES)
    for lane, (frm, to, lane_id) in enumerate(sc.LANE_INDICES):
        road = graph[frm][to]
        table[lane] = road[int(np.clip(lane_id + step, 0, len(road) - 1))]
    return table


def _neighbour_search_lanes() -> np.ndarray:
    """`Road.neighbour_vehicles` with connected lanes: (9, 9) bool, [query lane, searched lane].

    The query lane, each next road's lane of the same id (or its lane 0), and each previous
    road's lane of the same id (or its lane 0), as highway-env PR #667 searches them. Every
    lane here runs along +x from where its predecessor ends, so a vehicle's longitudinal
    coordinate plus highway-env's offset equals x - x0(query lane) on any searched lane.
    """
    graph = _graph()
    table = np.eye(NUM_LANES, dtype=bool)
    for lane, (frm, to, lane_id) in enumerate(sc.LANE_INDICES):
        for next_lanes in graph.get(to, {}).values():
            table[lane, next_lanes[lane_id] if lane_id < len(next_lanes) else next_lanes[0]] = True
        for to_dict in graph.values():
            if frm in to_dict:
                prev = to_dict[frm]
                table[lane, prev[lane_id] if lane_id < len(prev) else prev[0]] = True
    return table


NEXT_LANE = _next_lane_table().astype(np.int32)  # (9,)
SIDE_LANES = _side_lanes_table()  # (9, 2) int32, -1 = none
LEFT_LANE = _clipped_side_table(-1).astype(np.int32)  # (9,)
RIGHT_LANE = _clipped_side_table(+1).astype(np.int32)  # (9,)
SEARCH_LANES = _neighbour_search_lanes()  # (9, 9) bool


def wrap_to_pi(angle):
    """`utils.wrap_to_pi`: ((x + pi) % 2 pi) - pi, with Python's floored modulo.

    For y = x + pi in [-2 pi, 4 pi) the modulo is one conditional add or subtract of 2 pi,
    which is what numpy's remainder computes there, bit for bit (fmod is exact and y - 2 pi is
    exact on [2 pi, 4 pi); on [-2 pi, 0) numpy rounds y + 2 pi as here). XLA's `remainder`
    costs 30x a multiply-add per value on the CPU (12 ns); the headings of this road stay
    within that range. Beyond it, floor division: equal up to rounding.
    """
    # The barrier keeps XLA from folding (x + pi) - 2 pi into x - pi, which rounds differently.
    y = jax.lax.optimization_barrier(angle + np.pi)
    wrapped = jnp.where(y < 0, y + 2 * np.pi, jnp.where(y >= 2 * np.pi, y - 2 * np.pi, y))
    far = (y < -2 * np.pi) | (y >= 4 * np.pi)
    wrapped = jnp.where(far, y - 2 * np.pi * jnp.floor(y / (2 * np.pi)), wrapped)
    return wrapped - np.pi


def not_zero(x, eps: float = 1e-2):
    """`utils.not_zero`: x, or +-eps when |x| <= eps (sign of x, +eps at 0)."""
    return jnp.where(jnp.abs(x) > eps, x, jnp.where(x >= 0, eps, -eps))


def sine_offset(s):
    """Lateral offset (m) of the sine lane's centre at its longitudinal coordinate s (m)."""
    return sc.SINE_AMPLITUDE * jnp.sin(sc.SINE_PULSATION * s + sc.SINE_PHASE)


def sine_heading(s):
    """Heading (rad) of the sine lane at s (m): arctan(A w cos(w s + phase))."""
    return jnp.arctan(sc.SINE_AMPLITUDE * sc.SINE_PULSATION
                      * jnp.cos(sc.SINE_PULSATION * s + sc.SINE_PHASE))


def local_coordinates(position):
    """(s, r): (..., 9) longitudinal and lateral coordinates (m) on every lane.

    `StraightLane.local_coordinates` is a dot product with direction (1, 0) and lateral
    direction (-0, 1): exactly x - x0 and y - y0. The sine lane subtracts its offset from r.
    """
    x = position[..., 0:1]
    y = position[..., 1:2]
    s = x - LANE_X0
    r = y - LANE_Y0
    s_sine = s[..., SINE_LANE]
    r = r.at[..., SINE_LANE].add(-sine_offset(s_sine))
    return s, r


def lane_heading_at(s):
    """(..., 9) lane headings (rad) at per-lane longitudinal coordinates s (..., 9)."""
    return jnp.zeros_like(s).at[..., SINE_LANE].set(sine_heading(s[..., SINE_LANE]))


def closest_lane(position, heading):
    """`RoadNetwork.get_closest_lane_index(position, heading)`: (...,) int lane id.

    Minimises |r| + max(s - length, 0) + max(-s, 0) + |wrap_to_pi(heading - lane heading)|
    over the nine lanes; the first minimum wins, as numpy's argmin.

    Written as a running minimum over the lanes, on each lane's (...,) slice: XLA's CPU
    backend vectorises that, where an argmin reduction over the (..., 9) distances (strided,
    variadic) cost 3.6 ms of a 20 ms sub-step at 4096 envs.
    """
    s, r = local_coordinates(position)
    lane_heading = lane_heading_at(s)
    best = best_lane = None
    for lane in range(NUM_LANES):
        angle = jnp.abs(wrap_to_pi(heading - lane_heading[..., lane]))
        distance = (jnp.abs(r[..., lane]) + jnp.maximum(s[..., lane] - LANE_LENGTH[lane], 0.0)
                    + jnp.maximum(0.0 - s[..., lane], 0.0) + 1.0 * angle)
        if best is None:
            best, best_lane = distance, jnp.zeros(distance.shape, jnp.int32)
        else:  # strict '<': the first minimum wins
            closer = distance < best
            best = jnp.where(closer, distance, best)
            best_lane = jnp.where(closer, lane, best_lane)
    return best_lane


def on_lane(s, r, margin: float = 0.0):
    """`AbstractLane.on_lane`: |r| <= width/2 + margin and -5 <= s < length + 5 (m)."""
    return ((jnp.abs(r) <= HALF_WIDTH + margin)
            & (-sc.VEHICLE_LENGTH_FOR_LANES <= s)
            & (s < LANE_LENGTH + sc.VEHICLE_LENGTH_FOR_LANES))


def reachable(s, r):
    """`AbstractLane.is_reachable_from`: not forbidden, |r| <= 2 width, 0 <= s < length + 5."""
    return ((~LANE_FORBIDDEN) & (jnp.abs(r) <= 2 * sc.LANE_WIDTH) & (0 <= s)
            & (s < LANE_LENGTH + sc.VEHICLE_LENGTH_FOR_LANES))


def after_end(s):
    """`AbstractLane.after_end`: s > length - VEHICLE_LENGTH / 2 (m), per lane."""
    return s > LANE_LENGTH - sc.VEHICLE_LENGTH_FOR_LANES / 2
