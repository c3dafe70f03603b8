"""The family of moving worlds (tibki.sim.scenes): reproducible, clear of the sensor and of each other,
turning cars with each point's exact rigid flow, movers that stop and start."""
import math

import numpy as np
import pytest

from tibki.core.errors import TibkiError
from tibki.sim import CAR, Lidar, Mover, Primitive, Waypoints, simulate
from tibki.sim.scenes import LAYOUTS, SCENE_PERIOD, SCENE_SCANS, SENSORS, moving_scene, scene_family
from tibki.sim.world import GROUND

from test_sim_dynamic import _inside


def test_the_family_spans_layouts_sensors_and_beams_and_a_seed_repeats_its_world():
    family = scene_family([0, 1])
    assert len(family) == 2 * len(LAYOUTS) * len(SENSORS) * 2
    assert {(s.layout, s.sensor, s.beams) for s in family} == {(l, s, b) for l in LAYOUTS for s in SENSORS
                                                               for b in (16, 32)}
    assert moving_scene("crossing", 3).to_json() == moving_scene("crossing", 3).to_json()
    assert moving_scene("crossing", 3).to_json() != moving_scene("crossing", 4).to_json()
    with pytest.raises(TibkiError, match="layout must be one of"):
        moving_scene("motorway", 0)


@pytest.mark.parametrize("layout", LAYOUTS)
@pytest.mark.parametrize("sensor", SENSORS)
def test_movers_keep_clear_of_the_sensor_the_scene_and_each_other(layout, sensor):
    world = moving_scene(layout, 0, sensor)
    assert len(world.movers) >= 4
    statics = len(world.static.primitives)
    for i, pose in enumerate(world.sensor_poses(SCENE_SCANS)):
        frame = world.at(world.scan_time(i))
        assert frame.sdf(pose[:3, 3][None])[0][0] > 1.0  # the sensor is in no solid and 1 m from every one
        for m in range(statics, len(frame.primitives)):
            inside = _inside(frame.primitives[m])
            others = [p for j, p in enumerate(frame.primitives) if j != m and p.label != GROUND]
            assert min(p.sdf(inside).min() for p in others) > 0, (layout, sensor, i, m - statics)


def test_a_turning_car_rotates_with_its_path_and_each_point_gets_its_own_rigid_flow():
    arc = Waypoints((0.0, 1.0, 2.0), ((0.0, 0.0, 0.9), (4.0, 0.0, 0.9), (4.0, 4.0, 0.9)))  # east, then north
    car = Mover(Primitive("box", (0, 0, 0), (4.2, 1.8, 1.4), CAR), arc, turns=True)
    assert car.at(0.5).yaw == pytest.approx(0.0) and car.at(1.5).yaw == pytest.approx(math.pi / 2)
    corners = np.array([[2.1, 0.9, 0.0], [-2.1, -0.9, 0.0]]) + car.at(0.9).center  # on the car at 0.9 s
    flow = car.displacement(0.9, 1.1, corners)
    moved = corners + flow
    # the corners at 1.1 s: the centre moved to (4, 0.4) and the body turned by 90°
    centre = np.array(car.at(1.1).center)
    np.testing.assert_allclose(moved, centre + np.array([[-0.9, 2.1, 0.0], [0.9, -2.1, 0.0]]), atol=1e-12)
    assert not np.allclose(flow[0], flow[1])  # a turn is no translation


def test_scans_of_a_turning_car_carry_flow_that_lands_each_point_on_the_car_a_scan_later():
    world = moving_scene("crossing", 0, "standing")
    turning = [m for m in world.movers if m.turns]
    assert turning
    scans = simulate(world, Lidar(beams=16, azimuths=512, range_noise=0.0, dropout=0.0), world.sensor_poses(8))
    checked = 0
    for scan in scans[:-1]:
        t1 = scan.timestamp + SCENE_PERIOD
        for i, mover in enumerate(world.movers):
            if not mover.turns:
                continue
            on = np.flatnonzero(np.abs(mover.at(scan.timestamp).sdf(scan.points.astype(np.float64))) < 1e-3)
            if len(on):
                landed = scan.points[on].astype(np.float64) + scan.flow[on]
                assert np.abs(mover.at(t1).sdf(landed)).max() < 2e-3, i
                checked += len(on)
    assert checked > 20


def test_a_car_that_stops_keeps_its_heading_and_stands_still():
    stop = Waypoints((0.0, 1.0, 2.5, 3.0), ((10.0, 3.0, 0.9), (5.0, 3.0, 0.9), (5.0, 3.0, 0.9), (2.0, 3.0, 0.9)))
    assert stop.heading(1.7) == pytest.approx(math.pi)  # standing: the heading it arrived with
    car = Mover(Primitive("box", (0, 0, 0), (4.2, 1.8, 1.4), CAR), stop, turns=True)
    np.testing.assert_allclose(car.displacement(1.2, 2.2), 0.0)
    assert car.at(1.7).yaw == pytest.approx(math.pi)
    assert Waypoints((0.0, 1.0), ((1.0, 1.0, 0.0), (1.0, 1.0, 0.0))).heading(0.5) == 0.0  # never moves
