"""The layout a reviewer sees on opening the file: both cameras, the 3D scene, the plots, the log."""

from __future__ import annotations

import rerun.blueprint as rrb

from uav_replay.pipeline.disagree import KINDS as DISAGREEMENT_KINDS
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
        rrb.TimeSeriesView(name="Verifier: p(drone) of the tracked detection", origin=paths.METRICS_VERIFIER),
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


def compare_blueprint(variant: str, *, cameras: tuple[str, ...] = ("rgb", "thermal")) -> rrb.Blueprint:
    """The layout of an A/B review: per camera, A's view (A's boxes and B's, in B's colours) beside
    B's (B's boxes only) over the same image; one 3D view with truth and both estimates; error and
    latency plots with both series; the disagreements as lanes and as a log to step through."""
    names = {"rgb": "RGB", "thermal": "Thermal"}
    rows = []
    for cam in cameras:
        image = paths.image_path(cam)
        rows.append(rrb.Horizontal(
            rrb.Spatial2DView(name=f"{names[cam]}: A (+ B in blue)", origin=image),
            rrb.Spatial2DView(name=f"{names[cam]}: B {variant}", origin=image,
                              contents=["+ $origin", "+ $origin/truth", f"+ $origin/{variant}/**"]),
        ))
    plots = rrb.Vertical(
        rrb.TimeSeriesView(name="Disagreements: " + ", ".join(f"{i + 1} {k}" for i, k in enumerate(DISAGREEMENT_KINDS)),
                           origin="compare/lane"),
        rrb.TextLogView(name="A/B disagreements", origin=paths.COMPARE_LOG),
        rrb.TimeSeriesView(name="Position error, A and B (m)", origin=paths.METRICS_ERROR),
        rrb.TimeSeriesView(name="Stage latency, A and B (ms)", origin=paths.METRICS_LATENCY),
        row_shares=[0.8, 1.2, 1.2, 0.8],
    )
    scene = rrb.Spatial3DView(
        name="World: truth, A and B", origin=paths.WORLD,
        eye_controls=rrb.EyeControls3D(position=(-2.5, -4.5, 4.5), look_target=(4.0, 0.0, 1.2)),
    )
    return rrb.Blueprint(
        rrb.Horizontal(rrb.Vertical(*rows), rrb.Vertical(scene, plots, row_shares=[1.0, 1.6]), column_shares=[1.6, 1.0]),
        rrb.TimePanel(state="collapsed"),
        collapse_panels=True,
    )
