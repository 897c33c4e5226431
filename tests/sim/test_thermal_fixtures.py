"""The warm-fixture family (``recordings/warm_fixtures.toml``) as the FLIR renders it."""

from pathlib import Path

import numpy as np
import pytest

from uav_replay.app.simulate import load_scenario
from uav_replay.geometry import box_iou_xyxy
from uav_replay.pipeline.thermal import ThermalParams, detect_thermal
from uav_replay.sim.rig_sim import SimScene
from uav_replay.sim.trajectory import default_trajectory

FAMILY = Path(__file__).resolve().parents[2] / "recordings" / "warm_fixtures.toml"


@pytest.fixture(scope="module")
def scene():
    return SimScene(load_scenario("default", FAMILY), seed=21)


def _pose_in_view(scene, seed: int = 21):
    traj = default_trajectory(seed=seed)
    for t in np.arange(0.5, 10.0, 0.5):
        T = traj.poses(np.array([t]))[0]
        box = scene.thermal_box(T)
        if box.visible and box.x_min > 10 and box.x_max < 630:
            return T, np.array([box.x_min, box.y_min, box.x_max, box.y_max], float)
    raise AssertionError("the default flight never shows the drone to the FLIR")


def test_the_lamp_is_hotter_than_every_part_of_the_drone(scene):
    p = scene.scenario.thermal
    assert p.lamp_c > p.motor_c > p.body_c  # the family's point: the AGC's top is the lamp
    T, box = _pose_in_view(scene)
    img = scene.render_thermal(T, rng=np.random.default_rng(0))
    x1, y1, x2, y2 = box.astype(int)
    rest = img.copy()
    rest[y1:y2, x1:x2] = 0
    assert rest.max() >= 250 and rest.max() > int(img[y1:y2, x1:x2].max()) + 20  # the lamp tops the AGC


def test_the_local_method_boxes_the_drone_not_the_lamp(scene):
    T, box = _pose_in_view(scene)
    img = scene.render_thermal(T, rng=np.random.default_rng(1))
    res = detect_thermal(img, params=ThermalParams(method="local"))
    assert res.box_xyxy_px is not None and box_iou_xyxy(res.box_xyxy_px, box)[0, 0] >= 0.5
