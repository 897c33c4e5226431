"""The layout a reviewer sees on opening the file: both cameras, the 3D scene, the plots, the log."""

from __future__ import annotations

import rerun.blueprint as rrb

from uav_replay.viz import paths


def review_blueprint() -> rrb.Blueprint:
    cameras = rrb.Vertical(
        rrb.Spatial2DView(name="RGB (iPhone)", origin=paths.image_path("rgb")),
        rrb.Spatial2DView(name="Thermal (FLIR)", origin=paths.image_path("thermal")),
    )
    plots = rrb.Vertical(
        rrb.TimeSeriesView(name="Position error (m)", origin="metrics/error"),
        rrb.TimeSeriesView(name="ISO", origin=paths.METRIC_ISO),
        rrb.TimeSeriesView(name="Stage latency (ms)", origin="metrics/latency"),
        rrb.TextLogView(name="Check", origin=paths.LOG),
    )
    scene = rrb.Spatial3DView(
        name="World (VICON)", origin=paths.WORLD,
        eye_controls=rrb.EyeControls3D(position=(-2.5, -4.5, 4.5), look_target=(4.0, 0.0, 1.2)),
    )
    return rrb.Blueprint(
        rrb.Horizontal(cameras, scene, plots, column_shares=[1.1, 1.4, 1.0]),
        rrb.TimePanel(state="collapsed"),
        collapse_panels=True,
    )
