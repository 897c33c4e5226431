import numpy as np

from uav_replay.sim.drone import DIAGONAL_M, Part, drone_dimensions, phantom_mesh
from uav_replay.sim.scenario import ThermalParams
from uav_replay.sim.thermal import part_temperatures, warm_parts


def test_phantom_dimensions():
    m = phantom_mesh()
    motors = m.vertices_m[m.part_vertices((Part.MOTOR,))]
    centres = [motors[(np.sign(motors[:, 0]) == sx) & (np.sign(motors[:, 1]) == sy)].mean(axis=0)[:2]
               for sx in (-1, 1) for sy in (-1, 1)]
    assert np.linalg.norm(centres[0] - centres[3]) == np.float64(DIAGONAL_M) or \
        abs(np.linalg.norm(centres[0] - centres[3]) - 0.35) < 1e-3
    d = drone_dimensions()
    assert d["diagonal_m"] == 0.35 and 0.15 < d["height_m"] < 0.22 and d["width_m"] > 0.45


def test_normals_point_outward():
    m = phantom_mesh()
    for f, n, p in zip(m.faces, m.normals, m.parts):
        if p == Part.BODY:
            assert np.dot(n, m.vertices_m[f].mean(axis=0)) > 0


def test_thermal_parts_gear_cold_motors_hot():
    p = ThermalParams()
    warm = warm_parts(p)
    assert Part.MOTOR in warm and Part.BODY in warm and Part.GEAR not in warm and Part.ROTOR not in warm
    t = part_temperatures(phantom_mesh(), p)[:, 0]
    parts = phantom_mesh().parts
    assert t[parts == Part.MOTOR].min() > t[parts == Part.BODY].max() > t[parts == Part.GEAR].max()
