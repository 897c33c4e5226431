import numpy as np
import pytest

from uav_replay.geometry import make_T
from uav_replay.sim import SimScene
from uav_replay.sim.scenario import scenario_preset


@pytest.fixture(scope="module")
def scene():
    return SimScene(scenario_preset("default"), seed=0)


def test_box_contains_projected_centre_and_thermal_box_is_higher(scene):
    T = make_T(np.eye(3), [3.0, 0.0, 1.2])
    rgb, th = scene.rgb_box(T), scene.thermal_box(T)
    assert rgb.visible and rgb.occlusion == 0.0 and th.visible
    # drone 3 m ahead at the camera's height: centred horizontally within a few px
    assert abs((rgb.x_min + rgb.x_max) / 2 - 960) < 60
    # the RGB box includes the landing gear: its lower edge is further below the centre
    K = scene.rig.iphone.K
    half_h_m = (rgb.y_max - rgb.y_min) / K[1, 1] * 3.0
    assert 0.15 < half_h_m < 0.25                    # about the model's 188 mm height
    v_centre_rgb = ((rgb.y_min + rgb.y_max) / 2 - K[1, 2]) / K[1, 1]
    Kf = scene.rig.flir.K
    v_centre_th = ((th.y_min + th.y_max) / 2 - Kf[1, 2]) / Kf[1, 1]
    assert v_centre_th < v_centre_rgb               # image y down: thermal centre is higher


def test_pillar_occludes_and_off_image_is_invisible(scene):
    # behind the pillar (6, 2) as seen from the iPhone at (0.06, 0.07, 1.2)
    behind = make_T(np.eye(3), [8.0, 2.0 * 8.0 / 6.0 - 0.02, 1.2])
    b = scene.rgb_box(behind)
    assert b.occlusion > 0.5
    side = scene.rgb_box(make_T(np.eye(3), [1.0, 3.5, 1.2]))
    assert not side.visible and side.occlusion == 1.0
    half = scene.rgb_box(make_T(np.eye(3), [3.0, 2.0, 1.2]))   # straddles the left border
    assert half.visible and 0.0 < half.occlusion < 1.0 and half.x_min == 0.0


def test_render_single_frames(scene):
    T = make_T(np.eye(3), [3.0, 0.0, 1.2])
    rng = np.random.default_rng(0)
    img = scene.render_rgb(T, rng=rng)
    empty = scene.render_rgb(make_T(np.eye(3), [9.0, 3.9, 3.9]), rng=np.random.default_rng(0))
    assert img.shape == (1080, 1920, 3) and img.dtype == np.uint8
    b = scene.rgb_box(T)
    x0, y0, x1, y1 = int(b.x_min), int(b.y_min), int(b.x_max), int(b.y_max)
    diff = np.abs(img.astype(int) - empty.astype(int)).sum(axis=2)
    inside = diff[y0:y1, x0:x1].mean()
    assert inside > 20 and diff[:, :x0 - 10].mean() < 1.0   # drone drawn in its box only
    dark = scene.render_rgb(T, rng=np.random.default_rng(0), iso=12000, brightness=0.15, lights_on=False)
    assert dark.mean() < 0.6 * img.mean()
    th = scene.render_thermal(T, rng=np.random.default_rng(0))
    tb = scene.thermal_box(T)
    assert th.shape == (512, 640)
    roi = th[int(tb.y_min):int(tb.y_max) + 1, int(tb.x_min):int(tb.x_max) + 1]
    assert roi.max() >= 250 and np.median(th) < 120      # hot motors saturate, hall stays darker


def test_agc_rescales_when_the_drone_enters(scene):
    rng = lambda: np.random.default_rng(1)
    away = scene.render_thermal(make_T(np.eye(3), [0.5, 3.5, 1.2]), rng=rng())
    near = scene.render_thermal(make_T(np.eye(3), [3.0, 0.0, 1.2]), rng=rng())
    # the same wall patch is rendered darker once the hot motors set the top of the range
    patch = (slice(40, 80), slice(250, 300))
    assert near[patch].mean() < away[patch].mean() - 3
    fixed = scene.render_thermal(make_T(np.eye(3), [3.0, 0.0, 1.2]), rng=rng(), agc_range_c=(15.0, 60.0))
    fixed_away = scene.render_thermal(make_T(np.eye(3), [0.5, 3.5, 1.2]), rng=rng(), agc_range_c=(15.0, 60.0))
    assert abs(int(fixed[patch].mean()) - int(fixed_away[patch].mean())) <= 1
