"""`jaxmerge.road`'s tables and lane functions against highway-env's own `RoadNetwork`.

Everything is compared with the network of a reset `IntentMergeEnv` (the reference's road, speed
limits included), in float64: the JAX side runs in a float64 child process (`jax_road_values`,
through `float64.call_in_float64`; this process stays float32). Lookups are compared exactly;
coordinates within 1e-12 m (the straight lanes' coordinates are exact subtractions in both; the
sine lane's lateral offset goes through `sin`, whose numpy and XLA versions may differ by an
ulp).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from highway_env.road.lane import SineLane, StraightLane

from jaxmerge import road, traffic
from jaxmerge import scenario as sc
from jaxmerge.reference import IntentMergeEnv
from parity_tests.float64 import call_in_float64

COORD_TOL = 1e-12  # m: a few ulps of coordinates up to 500 m (see the module docstring)


@pytest.fixture(scope="module")
def network():
    env = IntentMergeEnv(sc.Scenario.nominal("IDLE"))
    env.reset()
    return env.road.network


@pytest.fixture(scope="module")
def reference_road():
    env = IntentMergeEnv(sc.Scenario.nominal("IDLE"))
    env.reset()
    return env.road


def lane(network, lane_id):
    return network.get_lane(sc.LANE_INDICES[lane_id])


def random_points(rng, n):
    """(n, 2) m positions over the road and around it, and (n,) headings (rad) in [-pi, pi)."""
    position = np.stack([rng.uniform(-20.0, 480.0, n), rng.uniform(-6.0, 20.0, n)], axis=-1)
    heading = rng.uniform(-np.pi, np.pi, n)
    return position, heading


def grid_points():
    """Positions on a 5 m x 0.5 m grid with heading 0: exact ties between lanes (e.g. y = 2 m
    is 2 m from lanes 0 and 1), to check that argmin keeps highway-env's first lane."""
    xs = np.arange(-10.0, 471.0, 5.0)
    ys = np.arange(-4.0, 18.5, 0.5)
    x, y = np.meshgrid(xs, ys, indexing="ij")
    position = np.stack([x.ravel(), y.ravel()], axis=-1)
    return position, np.zeros(len(position))


# ------------------------------------------------------------------------------ geometry
def test_lane_order_is_get_closest_lane_index_order(network):
    visited = [(f, t, i) for f, to_dict in network.graph.items() for t, lanes in to_dict.items()
               for i in range(len(lanes))]
    assert tuple(visited) == sc.LANE_INDICES


@pytest.mark.parametrize("lane_id", range(sc.NUM_LANES))
def test_lane_geometry(network, lane_id):
    ref = lane(network, lane_id)
    assert isinstance(ref, SineLane) == bool(road.IS_SINE[lane_id])
    assert isinstance(ref, StraightLane)
    np.testing.assert_array_equal(ref.direction, [1.0, 0.0])
    assert ref.start[0] == road.LANE_X0[lane_id]
    assert ref.start[1] == road.LANE_Y0[lane_id]  # the sine lane's straight axis
    assert ref.length == road.LANE_LENGTH[lane_id]
    assert bool(ref.forbidden) == bool(road.LANE_FORBIDDEN[lane_id])
    assert ref.width == sc.LANE_WIDTH
    assert ref.speed_limit == sc.SPEED_LIMIT
    if isinstance(ref, SineLane):
        assert (ref.amplitude, ref.pulsation, ref.phase) == (
            sc.SINE_AMPLITUDE, sc.SINE_PULSATION, sc.SINE_PHASE)


def test_obstacle(reference_road):
    (obstacle,) = reference_road.objects
    np.testing.assert_array_equal(obstacle.position, sc.OBSTACLE_POSITION)
    assert sc.LANE_ID[obstacle.lane_index] == traffic.OBSTACLE_LANE


# ------------------------------------------------------------------------------ lookups
@pytest.mark.parametrize("lane_id", range(sc.NUM_LANES))
def test_side_lanes(network, lane_id):
    expected = [sc.LANE_ID[i] for i in network.side_lanes(sc.LANE_INDICES[lane_id])]
    frm, to, idx = sc.LANE_INDICES[lane_id]
    left = [i for i in expected if sc.LANE_INDICES[i][2] == idx - 1]
    right = [i for i in expected if sc.LANE_INDICES[i][2] == idx + 1]
    assert road.SIDE_LANES[lane_id].tolist() == [left[0] if left else -1,
                                                  right[0] if right else -1]


@pytest.mark.parametrize("lane_id", range(sc.NUM_LANES))
def test_left_right_lanes(network, lane_id):
    """`ControlledVehicle.act`'s LANE_LEFT / LANE_RIGHT candidate: id -+1 clipped to the road."""
    frm, to, idx = sc.LANE_INDICES[lane_id]
    count = len(network.graph[frm][to])
    assert road.LEFT_LANE[lane_id] == sc.LANE_ID[(frm, to, int(np.clip(idx - 1, 0, count - 1)))]
    assert road.RIGHT_LANE[lane_id] == sc.LANE_ID[(frm, to, int(np.clip(idx + 1, 0, count - 1)))]


@pytest.mark.parametrize("lane_id", range(sc.NUM_LANES))
def test_next_lane(network, lane_id):
    """`RoadNetwork.next_lane` (no route) from positions where `follow_road` calls it: past the
    lane's end - 2.5 m, anywhere across the lane (and beyond its end)."""
    rng = np.random.default_rng(lane_id)
    ref_lane = lane(network, lane_id)
    for _ in range(50):
        s = rng.uniform(ref_lane.length - 2.5, ref_lane.length + 10.0)
        position = ref_lane.position(s, rng.uniform(-3.0, 3.0))
        got = network.next_lane(sc.LANE_INDICES[lane_id], position=position)
        assert sc.LANE_ID[got] == road.NEXT_LANE[lane_id], (s, position)


def test_neighbour_search_lanes(reference_road):
    """`Road.neighbour_vehicles`' lanes_offsets: a probe object in the middle of lane L is found
    from an ego at the start of query lane Q exactly when SEARCH_LANES[Q, L]."""
    from highway_env.vehicle.kinematics import Vehicle

    road_ = reference_road
    saved_vehicles, saved_objects = road_.vehicles, road_.objects
    try:
        for query in range(sc.NUM_LANES):
            for probe_lane in range(sc.NUM_LANES):
                q, p = lane(road_.network, query), lane(road_.network, probe_lane)
                ego = Vehicle(road_, q.position(0.0, 0.0))
                probe = Vehicle(road_, p.position(p.length / 2, 0.0))
                on = [i for i in range(sc.NUM_LANES)
                      if lane(road_.network, i).on_lane(probe.position, margin=1)]
                assert on == [probe_lane]  # unambiguous: the probe is on its lane only
                road_.vehicles, road_.objects = [ego, probe], []
                front, rear = road_.neighbour_vehicles(ego, sc.LANE_INDICES[query])
                found = probe in (front, rear)
                assert found == bool(road.SEARCH_LANES[query, probe_lane]), (query, probe_lane)
                if found:  # the offset puts the probe at x - x0(query) on the query lane
                    assert (front is probe) == (probe.position[0] - q.start[0] >= 0.0)
    finally:
        road_.vehicles, road_.objects = saved_vehicles, saved_objects


# ------------------------------------------------------------------------------ functions
def _points():
    position, heading = random_points(np.random.default_rng(0), 2000)
    grid, grid_heading = grid_points()
    return np.concatenate([position, grid]), np.concatenate([heading, grid_heading])


def _random_roads(road_, trials: int = 40):
    """Six vehicles at random on the road (any lane, s from -5 m to the lane's end, lateral
    +-2.5 m), `trials` times: (positions (trials, 6, 2), highway-env vehicles per trial)."""
    from highway_env.vehicle.kinematics import Vehicle

    rng = np.random.default_rng(1)
    positions, vehicles = [], []
    for _ in range(trials):
        lanes = rng.integers(0, sc.NUM_LANES, sc.NUM_VEHICLES)
        s = -5.0 + rng.uniform(0, 1, sc.NUM_VEHICLES) * (road.LANE_LENGTH[lanes] + 5)
        position = np.array([sc.lane_position(int(lane_), si, rng.uniform(-2.5, 2.5))
                             for lane_, si in zip(lanes, s, strict=True)])
        positions.append(position)
        vehicles.append([Vehicle(road_, p, speed=20.0) for p in position])
    return np.array(positions), vehicles


def jax_road_values(position, heading, road_positions, road_lanes):
    """The JAX side of this file's checks (run in the float64 child).

    Args:
        position: (N, 2) m; heading: (N,) rad: the points.
        road_positions: (T, 6, 2) m; road_lanes: (T, 6) lane ids: the random roads.

    Returns:
        dict of numpy arrays: s, r, lane_heading (N, 9); closest (N,); on_lane, reachable,
        after_end (N, 9); front, rear (T, 6, 10) neighbour slots (-1: none), for each vehicle
        as ego on its own lane then on each of the 9 lanes.
    """
    assert jnp.asarray(0.0).dtype == jnp.float64
    s, r = jax.jit(jax.vmap(road.local_coordinates))(position)
    out = {"s": s, "r": r, "lane_heading": jax.jit(jax.vmap(road.lane_heading_at))(s),
           "closest": jax.jit(jax.vmap(road.closest_lane))(position, heading),
           "on_lane": road.on_lane(s, r, traffic.NEIGHBOUR_MARGIN),
           "reachable": road.reachable(s, r), "after_end": road.after_end(s)}

    def neighbours(position, lanes):
        """(6, 10) front and rear slots (-1: none): each ego on its lane, then on lanes 0-8."""
        speed = jnp.full(sc.NUM_VEHICLES, 20.0)
        objects = traffic.make_objects(position, jnp.ones(sc.NUM_VEHICLES),  # heading 0
                                       jnp.zeros(sc.NUM_VEHICLES), speed, speed, lanes)
        egos = np.arange(sc.NUM_VEHICLES)
        found = [traffic.neighbours(objects, egos, query)
                 for query in [lanes] + [jnp.full(sc.NUM_VEHICLES, q) for q in range(9)]]
        return tuple(jnp.stack([pair[side].slot for pair in found], axis=1) for side in (0, 1))

    out["front"], out["rear"] = jax.jit(jax.vmap(neighbours))(road_positions, road_lanes)
    return {name: np.asarray(value) for name, value in out.items()}


@pytest.fixture(scope="module")
def checks(reference_road):
    """The points, the random roads, and the JAX values for them (from the float64 child)."""
    position, heading = _points()
    road_positions, road_vehicles = _random_roads(reference_road)
    road_lanes = np.array([[sc.LANE_ID[v.lane_index] for v in vs] for vs in road_vehicles],
                          np.int32)
    values = call_in_float64("parity_tests.test_road:jax_road_values", position, heading,
                             road_positions, road_lanes)
    return {"position": position, "heading": heading, "road_vehicles": road_vehicles,
            "road_lanes": road_lanes, **values}


def test_local_coordinates_and_lane_heading(network, checks):
    position = checks["position"]
    for lane_id in range(sc.NUM_LANES):
        ref_lane = lane(network, lane_id)
        ref = np.array([ref_lane.local_coordinates(p) for p in position])
        np.testing.assert_allclose(checks["s"][:, lane_id], ref[:, 0], rtol=0, atol=COORD_TOL)
        np.testing.assert_allclose(checks["r"][:, lane_id], ref[:, 1], rtol=0, atol=COORD_TOL)
        ref_heading = np.array([ref_lane.heading_at(si) for si in ref[:, 0]])
        np.testing.assert_allclose(checks["lane_heading"][:, lane_id], ref_heading, rtol=0,
                                   atol=1e-14)  # rad: arctan of a cos, an ulp or two apart


def test_closest_lane(network, checks):
    position, heading, got = checks["position"], checks["heading"], checks["closest"]
    expected = np.array([sc.LANE_ID[network.get_closest_lane_index(p, h)]
                         for p, h in zip(position, heading, strict=True)])
    wrong = np.flatnonzero(got != expected)
    assert wrong.size == 0, (f"{wrong.size} of {len(got)} differ, e.g. position "
                             f"{position[wrong[0]]}, heading {heading[wrong[0]]}: "
                             f"jax {got[wrong[0]]}, highway-env {expected[wrong[0]]}")
    # The grid's ties are there: some points have two lanes at the same distance.
    assert len(set(expected.tolist())) == sc.NUM_LANES


def test_on_lane_reachable_after_end(network, checks):
    """`on_lane(margin=1)`, `is_reachable_from`, `after_end` on every lane, at every point."""
    position = checks["position"]
    for lane_id in range(sc.NUM_LANES):
        ref_lane = lane(network, lane_id)
        np.testing.assert_array_equal(
            checks["on_lane"][:, lane_id],
            [ref_lane.on_lane(p, margin=traffic.NEIGHBOUR_MARGIN) for p in position])
        np.testing.assert_array_equal(checks["reachable"][:, lane_id],
                                      [ref_lane.is_reachable_from(p) for p in position])
        np.testing.assert_array_equal(checks["after_end"][:, lane_id],
                                      [ref_lane.after_end(p) for p in position])


def test_neighbours_on_random_roads(reference_road, checks):
    """`traffic.neighbours` against `Road.neighbour_vehicles` on random roads (plus the
    obstacle), every vehicle as ego, on its own lane and on each of the nine lanes."""
    road_ = reference_road
    saved = road_.vehicles
    found = 0
    try:
        for trial, vehicles in enumerate(checks["road_vehicles"]):
            road_.vehicles = vehicles
            everything = vehicles + road_.objects
            query = [checks["road_lanes"][trial]] + [np.arange(sc.NUM_LANES)]
            for ego in range(sc.NUM_VEHICLES):
                lanes = [int(query[0][ego])] + list(range(sc.NUM_LANES))
                for qi, q in enumerate(lanes):
                    ref_front, ref_rear = road_.neighbour_vehicles(vehicles[ego],
                                                                   sc.LANE_INDICES[q])
                    for slots, ref in ((checks["front"], ref_front), (checks["rear"], ref_rear)):
                        slot = slots[trial, ego, qi]
                        got = [everything[slot]] if slot >= 0 else []
                        assert got == ([ref] if ref is not None else []), (trial, ego, q)
                        found += ref is not None
    finally:
        road_.vehicles = saved
    assert found > 100  # the random roads do have neighbours to find
