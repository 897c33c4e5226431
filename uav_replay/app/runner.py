"""Replay a recording through every perception stage, one synchronised camera frame at a time.

The runner owns the per-recording state (trackers, lidar background, fusion filter, evaluators)
and calls the pure stages of ``pipeline/`` in order, timing each call (the stages themselves never
read the clock). It yields one :class:`FrameResult` per processed frame; the caller decides what to
do with it (``viz`` logs it to Rerun, ``frame`` dumps it, tests inspect it). Nothing here imports
rerun.

Order of work for one bundle (a camera frame and its partners, :mod:`uav_replay.replay.sync`):
modality switch from the ISO in force -> the camera's detector (track-guided window) -> box
tracker -> lidar scan (once per scan) -> localization (geometric or the paper's) -> 3D fusion ->
evaluation against VICON and the truth boxes.

Truth per camera (``report.json``'s ``truth``): the recording's own ``/truth/*/boxes`` when it
has them (a simulated recording); else the drone's VICON pose projected through the recorded
calibration (:mod:`uav_replay.pipeline.projection`, as ``train`` labels frames), which every real
recording with VICON, CameraInfo and ``/tf_static`` allows; else no detection evaluation, and
``evaluation_not_made`` says why in one line per evaluation. The lidar gives a box its range only
when a cluster agrees with the camera (:func:`~uav_replay.pipeline.localize.associate_cluster`);
``range_source`` counts how often it did.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, replace
from typing import Any, Iterator

import numpy as np

from uav_replay.app.report import ReportData, Series
from uav_replay.errors import MissingStreamError
from uav_replay.geometry import invert_T, make_T, transform_points
from uav_replay.pipeline.evaluate import Evaluator
from uav_replay.pipeline.frame import CameraCalibration, FrameResult, LidarFrame
from uav_replay.pipeline.lidar import (ClusterHistory, LidarBackground, LidarParams, LidarResult, scan_ranges_m,
                                       segment_scan)
from uav_replay.pipeline.localize import (AssociationParams, DroneSize, FusionFilter, FusionMeasurement, FusionParams,
                                          LocalizeParams, PaperCalibration, WidthCalibration, WidthCalibrationParams,
                                          associate_cluster, localize_geometric, localize_paper, remove_motion_blur,
                                          shape_ratio)
from uav_replay.pipeline.projection import project_drone_box, truth_hulls
from uav_replay.pipeline.modality import ModalityDecision, ModalityParams, ModalitySwitch
from uav_replay.pipeline.thermal import (BackgroundParams, StaticHeatModel, StaticHeatParams, ThermalBackground,
                                         ThermalParams, detect_thermal, roi_around_box)
from uav_replay.pipeline.thermal_track import FixtureCue, FixtureParams, track_exclusions
from uav_replay.pipeline.track import BoxTracker, TrackerInput, TrackerParams
from uav_replay.pipeline.verify import TrackVerifier, VerifierParams
from uav_replay.replay.clock import ClockModel, TimeMode, estimate_clock
from uav_replay.replay.prefetch import prefetch
from uav_replay.replay.sync import iter_bundles
from uav_replay.schemas.bundle import Bundle
from uav_replay.schemas.contract import FRAME_FLIR, FRAME_HOKUYO, FRAME_IPHONE, TRUTH_METADATA_NAME, Role
from uav_replay.schemas.records import CompressedImageRecord, RawImageRecord, TransformRecord

CAMERA_FRAMES = {"rgb": FRAME_IPHONE, "thermal": FRAME_FLIR}
IMAGE_ROLES = {"rgb": Role.RGB_IMAGE, "thermal": Role.THERMAL_IMAGE}
INFO_ROLES = {"rgb": Role.RGB_INFO, "thermal": Role.THERMAL_INFO}
TRUTH_ROLES = {"rgb": Role.TRUTH_RGB_BOXES, "thermal": Role.TRUTH_THERMAL_BOXES}
# Where a camera's truth boxes came from (report.json ``truth.<camera>.source``).
TRUTH_BOXES, TRUTH_VICON = "truth_boxes", "vicon_projected"


@dataclass(frozen=True, slots=True)
class RunParams:
    """Everything a run can be told. Defaults are the documented configuration.

    :param start_s: / :param end_s: window in seconds from the recording's start (None = open).
    :param cameras: which cameras to process.
    :param every: process every N-th frame of each camera (others are skipped entirely).
    :param method: localization reported as the headline: ``"geometric"`` or ``"paper"``.
    :param weights: RGB detector weights file; None = the shipped weights.
    :param drone: / :param drone_thermal: the drone's apparent size in RGB / thermal, for range from box size (m).
    :param passthrough: replay and log without perception (a quick look at a recording).
    :param workers: threads decoding camera frames ahead of the pipeline (0 = decode inline).
    :param rgb_full_frame_reduce: a whole-frame RGB search (no track to crop around, or the crop
        found nothing) runs on the frame decoded at 1/N resolution (``IMREAD_REDUCED_*``: N^2
        fewer pixels for the detector and a faster decode); boxes are mapped back to full-image
        px. 1 = native resolution. Crops around a track always use the full-resolution frame.
    :param rgb_detect_every: while a track is held, the RGB detector runs only on frames whose
        index is a multiple of N and the track coasts in between (those frames are neither decoded
        nor detected); without a track it runs on every frame. 2 = 30 Hz detection on a 60 fps
        camera. Every frame's image is still logged; detection figures count the frames the
        detector ran on.
    """

    start_s: float | None = None
    end_s: float | None = None
    cameras: tuple[str, ...] = ("rgb", "thermal")
    every: int = 1
    method: str = "geometric"
    weights: str | None = None
    time_mode: TimeMode = TimeMode.CORRECTED
    slop_ms: float = 12.5
    passthrough: bool = False
    workers: int = 1
    rgb_full_frame_reduce: int = 2
    rgb_detect_every: int = 1
    # DJI Phantom 4 Pro: 350 mm motor diagonal + 9.4" (239 mm) rotors -> 0.49 m wide side-on, 0.19 m tall;
    # the box runs from the landing gear (136 mm below the body centre) to the rotors (52 mm above).
    drone: DroneSize = DroneSize(width_m=0.49, height_m=0.19, centre_up_m=-0.042)
    # What the thermal camera sees is the hot part: the motors (248 mm apart side-on, ~40 mm each),
    # the body and the gimbal under it (-85 to +50 mm); rotors and landing gear sit near ambient.
    drone_thermal: DroneSize = DroneSize(width_m=0.30, height_m=0.12, centre_up_m=-0.0175)
    # Localize from the box at mid-exposure: the RGB box minus the smear over the recorded shutter time.
    deblur: bool = True
    # Range from size uses the width the lidar measured at in-plane sightings (None: the configured one).
    width_calibration: WidthCalibrationParams | None = WidthCalibrationParams()
    thermal: ThermalParams = ThermalParams()
    # The grey-level background (AGC-normalised, never learnt under the track) replaces the
    # thresholded static-heat model, which learns a hovering drone and misses AGC-hidden fixtures.
    thermal_static: StaticHeatParams | None = None  # None: no static-heat rejection
    thermal_background: BackgroundParams | None = BackgroundParams()  # None: no background rejection
    # A still track on a blob without a hot core is a warm fixture (pipeline/thermal_track.py).
    thermal_fixtures: FixtureParams | None = FixtureParams()  # None: no warm-fixture cue
    # The thermal crop verifier (pipeline/verify.py): "shipped", a weights file, or None for none.
    # The shipped one learnt real outdoor clips (drones against birds, aircraft) and two simulated
    # hall flights: on held-out real clips it cuts the frames boxed on birds / aircraft from 72 % to
    # 27 % and costs the simulated hall 0.3 points (README, "Thermal on real clips").
    thermal_verifier: str | None = "shipped"
    # The RGB (visible) crop verifier: each accepted box must also score p >= 0.5 in its frame.
    # Off by default: the shipped one learnt the real outdoor clips only, never a hall.
    rgb_verifier: str | None = None
    verify: VerifierParams = VerifierParams()
    tracker_rgb: TrackerParams = TrackerParams(birth_hits=1, max_misses=6)
    tracker_thermal: TrackerParams = TrackerParams(birth_hits=2, max_misses=5)
    lidar: LidarParams = LidarParams()
    modality: ModalityParams = ModalityParams()
    localize: LocalizeParams = LocalizeParams()
    association: AssociationParams = AssociationParams()
    fusion: FusionParams = FusionParams()
    rgb_params: Any = None  # pipeline.rgb.RgbParams; None = RgbParams(num_threads=1) (kept lazy: torch)

    def __post_init__(self) -> None:
        if self.every < 1:
            raise ValueError(f"expected every >= 1, found {self.every}")
        if self.rgb_detect_every < 1:
            raise ValueError(f"expected rgb_detect_every >= 1, found {self.rgb_detect_every}")
        if self.rgb_full_frame_reduce not in (1, 2, 4, 8):
            raise ValueError(f"expected rgb_full_frame_reduce in 1, 2, 4, 8, found {self.rgb_full_frame_reduce}")
        if self.method not in ("geometric", "paper"):
            raise ValueError(f"expected method 'geometric' or 'paper', found {self.method!r}")


@dataclass(frozen=True, slots=True)
class _Frame:
    """A decoded camera frame; ``reduce`` > 1: decoded at 1/reduce resolution (RGB whole-frame search)."""

    image: np.ndarray
    reduce: int = 1


def _pose_T(rec: TransformRecord) -> np.ndarray:
    return make_T(rec.rotation_xyzw, rec.translation_m)


class Runner:
    """Run perception over a :class:`~uav_replay.replay.source.Source`.

    :param source: an opened source. :param params: :class:`RunParams`.
    :param detector: an ``RgbDetector`` to use (tests share one); None loads ``params.weights``
        the first time an RGB frame needs it.
    """

    def __init__(self, source, *, params: RunParams = RunParams(), detector: Any = None,
                 clock: ClockModel | None = None, decodes: Any = None) -> None:
        """:param decodes: frames decoded once and shared with another runner of the same recording
            (``app.compare.SharedDecodes``: an A/B review); None decodes here."""
        self.source = source
        self.params = params
        self._detector = self._verified(detector) if detector is not None else None
        self.clock = clock
        self.decodes = decodes
        roles = {c.topic for c in source.channels}
        contract = source.contract
        cams = [c for c in params.cameras if contract.topic(IMAGE_ROLES[c]) in roles]
        if not cams:
            wanted = ", ".join(contract.topic(IMAGE_ROLES[c]) for c in params.cameras)
            raise MissingStreamError(f"expected a camera stream ({wanted}) in the recording, found none")
        self.cameras = tuple(cams)
        self.has_vicon = contract.topic(Role.VICON_DRONE) in roles
        self.has_lidar = contract.topic(Role.LIDAR) in roles
        self._roles = roles
        self.has_rig_pose = contract.topic(Role.VICON_RIG) in roles
        self.has_truth_boxes = {c: contract.topic(TRUTH_ROLES[c]) in roles for c in ("rgb", "thermal")}
        # The hull a projected truth box bounds: the recording's own drone when it describes one.
        meta = source.metadata(TRUTH_METADATA_NAME) if hasattr(source, "metadata") else None
        try:
            self.hulls = truth_hulls(json.loads(meta["json"]) if meta and "json" in meta else None)
        except (ValueError, TypeError, KeyError):
            self.hulls = truth_hulls(None)
        # frames per camera by truth: from truth boxes, projected VICON, or none to evaluate against
        self.truth_frames: dict[str, dict[str, int]] = {c: {TRUTH_BOXES: 0, TRUTH_VICON: 0, "none": 0}
                                                        for c in ("rgb", "thermal")}
        # localized boxes by where their range came from, and why a scan's clusters were refused
        self.range_source: dict[str, dict[str, Any]] = {c: {"lidar": 0, "camera": 0, "lidar_refused": {}}
                                                        for c in ("rgb", "thermal")}
        self.trackers = {"rgb": BoxTracker(params.tracker_rgb), "thermal": BoxTracker(params.tracker_thermal)}
        self.switch = ModalitySwitch(params.modality)
        self.fusion = FusionFilter(params.fusion)
        self.background: LidarBackground | None = None
        self.cluster_history = ClusterHistory()
        self.paper_calibration: dict[str, PaperCalibration] = {}
        self.width_calibration: dict[str, WidthCalibration] = {}
        if params.width_calibration is not None:
            self.width_calibration = {"rgb": WidthCalibration(params.drone.width_m, params.width_calibration),
                                      "thermal": WidthCalibration(params.drone_thermal.width_m,
                                                                  params.width_calibration)}
        self.eval_position = {s: Evaluator() for s in ("rgb", "thermal", "fused")}
        self.eval_paper = {s: Evaluator() for s in ("rgb", "thermal")}
        self.eval_detection = {s: Evaluator() for s in ("rgb", "thermal")}
        self.stage_s: dict[str, list[float]] = {}
        self.frames = {"rgb": 0, "thermal": 0}
        # boxes not localized, per camera and reason ("edge": cut by the frame; "shape": not the drone's proportions)
        self.not_localized: dict[str, dict[str, int]] = {"rgb": {"edge": 0, "shape": 0}, "thermal": {"edge": 0, "shape": 0}}
        self.report = ReportData(summary={}, series={s: Series() for s in ("rgb", "thermal", "fused")})
        self.trajectories: dict[str, list[np.ndarray]] = {"truth": [], "rgb": [], "thermal": [], "fused": []}
        self._calib: dict[str, CameraCalibration] = {}
        self._dist: dict[str, np.ndarray] = {}  # each camera's recorded distortion (plumb_bob), for the truth box
        self._T_rig_lidar: np.ndarray | None = None
        self._last_t: dict[str, int] = {}
        self._fusion_t: int | None = None
        self._lidar: LidarFrame | None = None
        self._decision: ModalityDecision | None = None
        self.static_heat: StaticHeatModel | None = None  # created at the first thermal frame
        self.thermal_background: ThermalBackground | None = None  # likewise
        self.fixture_cue = FixtureCue(params.thermal_fixtures) if params.thermal_fixtures is not None else None
        self.verifiers: dict[str, TrackVerifier] = {}
        if params.thermal_verifier is not None and "thermal" in params.cameras and not params.passthrough:
            from uav_replay.app.weights import load_verifier

            self.verifiers["thermal"] = TrackVerifier(load_verifier(params.thermal_verifier, modality="thermal"),
                                                      params.verify)
        self.unverified = {c: 0 for c in self.verifiers}  # frames whose track the verifier withheld
        self.t0_ns: int | None = None
        self.sync_stats = None
        self.skipped: list[str] = []

    # -- helpers -----------------------------------------------------------------------------
    def _time(self, stage: str, t0: float, out: FrameResult) -> None:
        dt = time.perf_counter() - t0
        out.latency_ms[stage] = 1000.0 * dt
        s = self.stage_s.setdefault(stage, [0, 0.0])
        s[0] += 1
        s[1] += dt

    def _verified(self, detector):
        """``detector``, wrapped in the RGB crop verifier when the params ask for one."""
        if self.params.rgb_verifier is None:
            return detector
        from uav_replay.app.weights import load_verifier
        from uav_replay.pipeline.verify import VerifiedDetector

        return VerifiedDetector(detector, load_verifier(self.params.rgb_verifier, modality="visible"))

    def detector(self):
        if self._detector is None:
            from uav_replay.pipeline.rgb import RgbParams
            from uav_replay.app.weights import load_detector

            # One torch thread: the other core decodes ahead (prefetch) and runs the rest of the
            # pipeline; two intra-op threads on two busy cores measured 4-7x slower per call.
            params = self.params.rgb_params or RgbParams(num_threads=1)
            self._detector = self._verified(load_detector(self.params.weights, params=params))
        return self._detector

    def _calibration(self, b: Bundle) -> CameraCalibration | None:
        cam = b.camera
        if cam in self._calib:
            return self._calib[cam]
        if b.camera_info is None or b.tf_static is None:
            return None
        T_rig_cam = None
        for tf in b.tf_static.transforms:
            if tf.child_frame == b.camera_info.frame_id or tf.child_frame == CAMERA_FRAMES[cam]:
                T_rig_cam = _pose_T(tf)
            if tf.child_frame == FRAME_HOKUYO:
                self._T_rig_lidar = _pose_T(tf)
        if T_rig_cam is None:
            return None
        c = CameraCalibration(np.asarray(b.camera_info.k, float), b.camera_info.width, b.camera_info.height, T_rig_cam)
        self._calib[cam] = c
        self._dist[cam] = np.asarray(b.camera_info.d, float).reshape(-1)
        return c

    def calibration(self, camera: str) -> CameraCalibration | None:
        return self._calib.get(camera)

    @property
    def T_rig_lidar(self) -> np.ndarray | None:
        return self._T_rig_lidar

    # -- the loop ----------------------------------------------------------------------------
    def frames_iter(self) -> Iterator[FrameResult]:
        """Yield one :class:`FrameResult` per processed frame, in common-clock order."""
        # passthrough decodes nothing, so a pool would only add a hand-off per frame
        workers = 0 if self.params.passthrough else self.params.workers
        for b, frame in prefetch(self.bundles(), self.decode_ahead, workers=workers):
            yield self.process(b, frame)

    def bundles(self) -> Iterator[Bundle]:
        """The bundles this run processes (window, ``every``), and the run's time origin, clock
        and sync counts set from them; what :meth:`frames_iter` feeds to :meth:`process`."""
        p = self.params
        src = self.source
        start_ns = src.start_ns
        if start_ns is None:
            first = next(iter(src.iter_raw()), None)
            start_ns = first.log_time_ns if first is not None else 0
        self.t0_ns = int(start_ns)
        w0 = None if p.start_s is None else int(start_ns + p.start_s * 1e9)
        w1 = None if p.end_s is None else int(start_ns + p.end_s * 1e9)
        if self.clock is None:
            self.clock = estimate_clock(src, mode=p.time_mode, contract=src.contract)
        stream = iter_bundles(src, clock=self.clock, cameras=self.cameras, slop_ns=int(p.slop_ms * 1e6),
                              start_ns=w0, end_ns=w1, contract=src.contract)
        self.sync_stats = stream.stats
        return (b for b in stream if b.index % p.every == 0)

    def follow(self, leader: "Runner") -> None:
        """Take ``leader``'s time origin, clock and sync counts: this runner processes the
        bundles of ``leader``'s :meth:`bundles` (an A/B review reads and syncs them once)."""
        self.t0_ns, self.clock, self.sync_stats = leader.t0_ns, leader.clock, leader.sync_stats

    def _decode(self, b: Bundle, *, reduce: int = 1) -> np.ndarray | None:
        """The frame as an array (thermal ``(H, W) uint8``, RGB ``(H, W, 3)`` BGR); None in passthrough.

        :param reduce: RGB JPEG only: decode at 1/reduce resolution.
        """
        if self.params.passthrough:
            return None
        if self.decodes is not None:
            return self.decodes.get(b, reduce, lambda: self._decode_now(b, reduce))
        return self._decode_now(b, reduce)

    def _decode_now(self, b: Bundle, reduce: int) -> np.ndarray:
        f = b.frame
        if b.camera == "thermal":
            return f.to_array() if isinstance(f, RawImageRecord) else f.decode()[..., 0]
        if isinstance(f, CompressedImageRecord):
            return f.decode(reduce)
        img = f.to_array()
        return img if reduce == 1 else _shrink(img, reduce)

    def decode_ahead(self, b: Bundle) -> _Frame | None:
        """What a prefetch worker decodes: speculative for RGB (the runner's state when submitted).

        An RGB frame the detector will likely not see (the modality in use is thermal and the ISO
        is outside the both-usable band) is not decoded; without a track to crop around, it is
        decoded at the whole-frame search's reduced resolution. :meth:`process` decodes whatever
        it needs that the guess missed.
        """
        if self.params.passthrough:
            return None
        if b.camera == "thermal":
            return _Frame(self._decode(b))
        if not self._rgb_detector_likely(b) or self._rgb_coasts(b):
            return None
        r = 1 if self.trackers["rgb"].has_track else self.params.rgb_full_frame_reduce
        return _Frame(self._decode(b, reduce=r), r)

    def _rgb_coasts(self, b: Bundle) -> bool:
        """Whether this RGB frame is one the track coasts over (``rgb_detect_every`` > 1)."""
        n = self.params.rgb_detect_every
        return n > 1 and self.trackers["rgb"].has_track and b.index % n != 0

    def _rgb_detector_likely(self, b: Bundle) -> bool:
        d = self._decision
        if d is None or b.iso is None or d.modality == "rgb":
            return True
        m = self.params.modality
        return m.band_iso > 0 and m.iso_threshold - m.band_iso / 2 <= b.iso < m.iso_threshold + m.band_iso / 2

    def step(self, b: Bundle, *, image: np.ndarray | None = None) -> FrameResult:
        """Process one bundle. ``image``: the full-resolution frame already decoded, or None."""
        return self.process(b, None if image is None else _Frame(image))

    def _full_image(self, b: Bundle, frame: _Frame | None, out: FrameResult) -> np.ndarray:
        if frame is not None and frame.reduce == 1:
            return frame.image
        t0 = time.perf_counter()
        img = self._decode(b)
        self._time("decode", t0, out)
        return img

    def _whole_input(self, b: Bundle, frame: _Frame | None, full: np.ndarray | None, out: FrameResult) -> np.ndarray:
        """The image a whole-frame RGB search runs on: 1/``rgb_full_frame_reduce`` resolution."""
        r = self.params.rgb_full_frame_reduce
        if frame is not None and frame.reduce == r:
            return frame.image
        if full is None and frame is not None and frame.reduce == 1:
            full = frame.image
        if full is not None:
            return full if r == 1 else _shrink(full, r)
        if r == 1:
            return self._full_image(b, frame, out)
        t0 = time.perf_counter()
        small = self._decode(b, reduce=r)
        self._time("decode", t0, out)
        return small

    def _detect_whole(self, det, small: np.ndarray):
        """Whole-frame RGB search on the reduced image; boxes mapped back to full-image px."""
        res = det.detect(small)
        r = self.params.rgb_full_frame_reduce
        if r == 1:
            return res
        f = np.float32(r)
        return replace(res, candidates_xyxy_px=res.candidates_xyxy_px * f, boxes_xyxy_px=res.boxes_xyxy_px * f,
                       window_xyxy_px=np.asarray(res.window_xyxy_px) * r)

    def process(self, b: Bundle, frame: _Frame | None) -> FrameResult:
        """Process one bundle; ``frame``: what :meth:`decode_ahead` returned for it (or None).
        Call once per bundle, in the order of :meth:`bundles`."""
        p = self.params
        out = FrameResult(b.camera, b.index, b.t_ns, b)
        self.frames[b.camera] += 1
        calib = self._calibration(b)
        if b.T_world_drone is not None:
            out.truth_m = np.asarray(b.T_world_drone.translation_m, float)
        truth_kind = self._truth_box(b, out, calib)
        self.truth_frames[b.camera][truth_kind or "none"] += 1
        if b.camera == "rgb" and b.iso is not None:
            self._decision = self.switch.step(b.iso)
        out.modality = self._decision
        active_modality = self._decision.modality if self._decision is not None else "rgb"
        both = self._decision.both_usable if self._decision is not None else True
        out.active = active_modality == b.camera
        out.segments = (("dark" if active_modality == "thermal" else "lit"),)
        if p.passthrough:  # no perception: the scan is still logged as geometry
            if b.scan is not None and (self._lidar is None or self._lidar.stamp_ns != b.scan.stamp_ns):
                self._lidar = _raw_scan(b.scan)
                out.lidar_is_new = True
            out.lidar = self._lidar
            return out
        T_world_rig = _pose_T(b.T_world_rig) if b.T_world_rig is not None else None

        # Lidar: once per scan (several camera frames share the nearest scan).
        if b.scan is not None and self.has_lidar:
            if self._lidar is None or self._lidar.stamp_ns != b.scan.stamp_ns:
                t0 = time.perf_counter()
                self._lidar = self._process_scan(b, T_world_rig)
                self._time("lidar", t0, out)
                out.lidar_is_new = True
            out.lidar = self._lidar
        in_plane = bool(out.lidar is not None and len(out.lidar.result.clusters) > 0)
        out.segments += ("in_plane" if in_plane else "out_of_plane",)

        # Detection runs for thermal always, for RGB when light allows (or both usable), and with
        # rgb_detect_every > 1 only on every N-th frame while a track is held: the frames between
        # are skipped by the tracker too, so its next dt spans them.
        tracker = self.trackers[b.camera]
        run_detector = b.camera == "thermal" or out.active or both
        coast = b.camera == "rgb" and run_detector and self._rgb_coasts(b)
        run_detector = run_detector and not coast
        if not coast:
            # A frame delivered out of order (a reordered message) steps back in time: treat it as dt 0.
            dt_s = max((b.t_ns - self._last_t[b.camera]) / 1e9, 0.0) if b.camera in self._last_t else 0.0
            self._last_t[b.camera] = max(b.t_ns, self._last_t.get(b.camera, b.t_ns))
        if run_detector:
            predicted = tracker.predict_box_xyxy_px(dt_s) if tracker.has_track else None
            if b.camera == "thermal":
                t0 = time.perf_counter()
                img = frame.image if frame is not None else self._decode(b)
                self._time("decode", t0, out)
                t0 = time.perf_counter()
                if p.thermal_static is not None and (self.static_heat is None
                                                     or self.static_heat.shape_px != img.shape[:2]):
                    self.static_heat = StaticHeatModel(img.shape[:2], params=p.thermal_static)
                static = self.static_heat
                if p.thermal_background is not None and (self.thermal_background is None
                                                         or self.thermal_background.shape_px != img.shape[:2]):
                    self.thermal_background = ThermalBackground(img.shape[:2], params=p.thermal_background)
                bg = self.thermal_background
                roi = roi_around_box(predicted, img.shape[:2]) if predicted is not None else None
                th = detect_thermal(img, params=p.thermal, roi_xyxy=roi, static=static, background=bg)
                if roi is not None and th.box_xyxy_px is None:  # lost in the window: search everything
                    th = detect_thermal(img, params=p.thermal, static=static, background=bg)
                if static is not None:  # after detecting: the model describes the past frames
                    static.observe(img, th.threshold, dt_s=dt_s)
                self._time("detect_thermal", t0, out)
                out.thermal = th
                out.candidates_xyxy_px = np.array([c.box_xyxy_px for c in th.candidates], float).reshape(-1, 4)
                out.candidate_scores = np.array([c.score for c in th.candidates], float)
                boxes, scores = th.boxes_xyxy_px, th.scores
            else:
                det = self.detector()
                if predicted is not None:  # a crop around the track, at full resolution
                    img = self._full_image(b, frame, out)
                    t0 = time.perf_counter()
                    res = det.detect(img, roi_xyxy=predicted)
                    if len(res.boxes_xyxy_px) == 0:  # lost in the window: search everything
                        res = self._detect_whole(det, self._whole_input(b, frame, img, out))
                else:
                    small = self._whole_input(b, frame, None, out)
                    t0 = time.perf_counter()
                    res = self._detect_whole(det, small)
                self._time("detect_rgb", t0, out)
                out.rgb = res
                out.candidates_xyxy_px, out.candidate_scores = res.candidates_xyxy_px, res.candidate_scores
                boxes, scores = res.boxes_xyxy_px, res.scores
            t0 = time.perf_counter()
            cue = self.fixture_cue if b.camera == "thermal" else None
            if cue is not None:  # a known warm fixture's detection is not for the tracker
                scores = cue.gate_scores(boxes, scores)
            verifier = self.verifiers.get(b.camera)
            if verifier is not None:  # a detection that is not a drone's is not for the tracker either
                scores, prob = verifier.gate_scores(img, boxes, scores)
            out.track = tracker.step(TrackerInput(dt_s, np.asarray(boxes, float).reshape(-1, 4),
                                                  np.asarray(scores, float).reshape(-1)))
            if cue is not None:
                cue.update(out.track, out.thermal, boxes, dt_s=dt_s)
            if verifier is not None:
                out.verified = verifier.judge(out.track.track_id, out.track.chosen_index, prob)
                self.unverified[b.camera] += out.track.track_id is not None and not out.verified
                if out.track.chosen_index >= 0:
                    out.verifier_probability = float(prob[out.track.chosen_index])
            self._time(f"track_{b.camera}", t0, out)
            if b.camera == "thermal" and self.thermal_background is not None:
                # After tracking: never learn the confirmed track (a hovering drone stays foreground).
                t0 = time.perf_counter()
                keep = track_exclusions(out.track, self.fixture_cue)
                self.thermal_background.observe(img, dt_s=dt_s, exclude_xyxy_px=keep,
                                                fit=out.thermal.background_fit)
                dt_bg = time.perf_counter() - t0  # part of the detector's cost (same call count)
                self.stage_s["detect_thermal"][1] += dt_bg
                out.latency_ms["detect_thermal"] += 1000.0 * dt_bg
            if out.verified is False:
                pass  # the track is not (yet) a drone's: no detection, nothing localized
            elif out.track.chosen_index >= 0:
                out.detection_xyxy_px = np.asarray(boxes[out.track.chosen_index], float)
                out.detection_score = float(scores[out.track.chosen_index])
            elif len(boxes) and not tracker.has_track and verifier is None:
                out.detection_xyxy_px = np.asarray(boxes[0], float)
                out.detection_score = float(scores[0])
            if truth_kind is not None and (out.truth_visible or out.detection_xyxy_px is not None):
                self.eval_detection[b.camera].add_detection(out.detection_xyxy_px, out.detection_score,
                                                            out.truth_xyxy_px, segments=out.segments)

        # Localization from the tracked box (the detection when the track is not confirmed yet).
        box = out.track.box_xyxy_px if out.track is not None and out.track.box_xyxy_px is not None \
            and out.detection_xyxy_px is not None else out.detection_xyxy_px
        # A detection cut by the frame's edge (the drone entering or leaving the view) is counted
        # as a detection but not localized: range from its apparent size would be wrong (an RGB box
        # cut by the edge put the drone 35 % too far on average, seed 60).
        cut = (out.detection_xyxy_px is not None and calib is not None
               and _touches_frame_edge(out.detection_xyxy_px, width_px=calib.width, height_px=calib.height))
        if box is not None and calib is not None and T_world_rig is not None and not cut:
            t0 = time.perf_counter()
            if p.deblur and b.exposure is not None and out.track is not None and out.track.x_post is not None:
                box = remove_motion_blur(box, out.track.x_post[4:6], b.exposure.exposure_time_s)
            # A box without the drone's proportions (a thermal blob reduced to the motors) does not
            # show the whole drone either (LocalizeParams.max_shape_ratio).
            q = shape_ratio(box, K=calib.K, drone=p.drone_thermal if b.camera == "thermal" else p.drone,
                            oblique=p.localize.oblique)
            if p.localize.accepts_shape(q):
                self._localize(out, box, calib, T_world_rig)
            else:
                self.not_localized[b.camera]["shape"] += 1
                out.not_localized = f"shape ratio {q:.2f}"
            self._time("localize", t0, out)
        elif cut and calib is not None:
            self.not_localized[b.camera]["edge"] += 1
            out.not_localized = "edge"

        # Fusion: the filter runs on the common clock across both cameras.
        if self._fusion_t is not None or out.position_m is not None:
            dt_f = 0.0 if self._fusion_t is None else (b.t_ns - self._fusion_t) / 1e9
            meas = []
            if out.position_m is not None and (out.active or b.camera == "thermal"):
                meas.append(FusionMeasurement(out.position_m, b.camera))
            fo = self.fusion.step(max(dt_f, 0.0), meas)
            self._fusion_t = b.t_ns
            if meas and fo is not None and getattr(fo, "position_world_m", None) is not None:
                out.fused_m = np.asarray(fo.position_world_m, float)

        self._evaluate(out, calib, T_world_rig)
        return out

    def _process_scan(self, b: Bundle, T_world_rig: np.ndarray | None) -> LidarFrame:
        scan = b.scan
        # error codes and limits by the scan's own message (a UTM-30LX writes 0.001 m for no echo)
        r = scan_ranges_m(scan.ranges_m, range_min_m=scan.range_min_m, range_max_m=scan.range_max_m)
        ang = scan.angles_rad
        if self.background is None or self.background.n_beams != len(r):  # a scanner of another geometry
            self.background = LidarBackground(len(r), self.params.lidar)
        res = segment_scan(r, ang, background=self.background, params=self.params.lidar)
        self.background.observe(r, res.foreground_mask)
        valid = np.isfinite(r)
        pts = np.stack([r * np.cos(ang), r * np.sin(ang), np.zeros_like(r)], axis=1)
        ids = np.full(len(r), -1, int)
        for k, c in enumerate(res.clusters):
            ids[c.first_beam:c.last_beam + 1] = np.where(res.foreground_mask[c.first_beam:c.last_beam + 1], k, -1)
        centres = np.array([c.centre_lidar_m for c in res.clusters], float).reshape(-1, 3)
        if T_world_rig is not None and self._T_rig_lidar is not None and len(centres):
            centres_w = transform_points(T_world_rig @ self._T_rig_lidar, centres)
        else:
            centres_w = np.zeros((0, 3))
        self.cluster_history.step(centres_w)
        return LidarFrame(scan.stamp_ns, pts[valid], ids[valid], res, centres_w)

    def _localize(self, out: FrameResult, box: np.ndarray, calib: CameraCalibration, T_world_rig: np.ndarray) -> None:
        p = self.params
        T_world_cam = T_world_rig @ calib.T_rig_cam
        lidar_pt = None
        cluster = None
        T_world_lidar = T_world_rig @ self._T_rig_lidar if self._T_rig_lidar is not None else None
        drone = p.drone_thermal if out.camera == "thermal" else p.drone
        width_cal = self.width_calibration.get(out.camera)
        if width_cal is not None and width_cal.width_m != drone.width_m:
            drone = replace(drone, width_m=width_cal.width_m)
        counts = self.range_source[out.camera]
        if out.lidar is not None and T_world_lidar is not None and len(out.lidar.centres_world_m):
            # A cluster is the drone's only when it agrees with the camera (bearing, range, extent).
            clusters = out.lidar.result.clusters
            inc = float(out.bundle.scan.angle_increment_rad) if out.bundle.scan is not None else 0.0
            a = associate_cluster(box, K=calib.K, T_world_cam=T_world_cam, T_world_lidar=T_world_lidar, drone=drone,
                                  centres_world_m=out.lidar.centres_world_m,
                                  lengths_m=np.array([c.length_geometric_m for c in clusters]),
                                  beam_increment_rad=inc, seen_off_ray=self.cluster_history.seen_off_ray,
                                  params=p.association, localize=p.localize)
            self.cluster_history.mark(a.off_ray)
            if a.index >= 0:
                lidar_pt = out.lidar.centres_world_m[a.index]
                cluster = clusters[a.index]
            elif a.reason != "no cluster":
                counts["lidar_refused"][a.reason] = counts["lidar_refused"].get(a.reason, 0) + 1
        est = localize_geometric(box, K=calib.K, T_world_cam=T_world_cam, drone=drone,
                                 lidar_point_world_m=lidar_pt, T_world_lidar=T_world_lidar, params=p.localize)
        if width_cal is not None:
            width_cal.observe(est, calib.K, oblique=p.localize.oblique)
        counts["lidar" if est.range_source == "lidar" else "camera"] += 1
        out.estimate = est
        # The paper's method: calibrate at the first in-plane sighting, then scale by box width.
        cal = self.paper_calibration.get(out.camera)
        if cluster is not None and cal is None:
            cal = PaperCalibration.from_crossing(D_m=cluster.mean_range_m, L_m=cluster.length_m, box_xyxy_px=box)
            self.paper_calibration[out.camera] = cal
        if cal is not None:
            out.paper = localize_paper(box, K=calib.K, T_world_cam=T_world_cam, calibration=cal,
                                       lidar_D_m=cluster.mean_range_m if cluster is not None else None,
                                       lidar_L_m=cluster.length_m if cluster is not None else None)
        if p.method == "paper" and out.paper is not None:
            out.position_m = np.asarray(out.paper.position_world_m, float)
        else:
            out.position_m = np.asarray(est.position_world_m, float)

    def _truth_box(self, b: Bundle, out: FrameResult, calib: CameraCalibration | None) -> str | None:
        """Set this frame's truth box; returns where it came from (``TRUTH_*``), None: no truth for it.

        A recording with ``/truth/<camera>/boxes`` is judged by them alone (a frame without its
        message has no truth); one without is judged by the drone's VICON pose projected into the
        camera (the hull :func:`~uav_replay.pipeline.projection.truth_hulls` gives), when the pose,
        the rig pose and the camera's calibration are known at this frame.
        """
        if self.has_truth_boxes[b.camera]:
            if b.truth is None:
                return None
            if not b.truth.boxes:  # the drone in no box: not visible
                return TRUTH_BOXES
            tb = b.truth.boxes[0]
            out.truth_visible = bool(tb.visible)
            out.truth_xyxy_px = tb.xyxy if tb.visible else None
            return TRUTH_BOXES
        if calib is None or b.T_world_drone is None or b.T_world_rig is None:
            return None
        T_cam_drone = invert_T(_pose_T(b.T_world_rig) @ calib.T_rig_cam) @ _pose_T(b.T_world_drone)
        box, _ = project_drone_box(calib.K, self._dist.get(b.camera, np.zeros(0)), T_cam_drone,
                                   self.hulls[b.camera], (calib.width, calib.height))
        out.truth_visible = box is not None
        out.truth_xyxy_px = box
        return TRUTH_VICON

    def _evaluate(self, out: FrameResult, calib: CameraCalibration | None, T_world_rig: np.ndarray | None) -> None:
        t_s = (out.t_ns - (self.t0_ns or 0)) / 1e9
        truth = out.truth_m
        if truth is not None and out.camera == self.cameras[0]:
            self.report.truth_t_s.append(t_s)
            self.report.truth_m.append(truth)
        R_cam_world = None
        if calib is not None and T_world_rig is not None:
            R_cam_world = invert_T(T_world_rig @ calib.T_rig_cam)[:3, :3]
        if out.position_m is not None:
            self.report.series[out.camera].add(t_s, out.position_m, truth)
            if truth is not None:
                self.eval_position[out.camera].add_position(out.position_m, truth, R_cam_world=R_cam_world,
                                                            segments=out.segments)
        if out.paper is not None and truth is not None:
            self.eval_paper[out.camera].add_position(out.paper.position_world_m, truth, R_cam_world=R_cam_world,
                                                     segments=out.segments)
        if out.fused_m is not None:
            self.report.series["fused"].add(t_s, out.fused_m, truth)
            if truth is not None:
                self.eval_position["fused"].add_position(out.fused_m, truth, R_cam_world=R_cam_world,
                                                         segments=out.segments)

    # -- results -----------------------------------------------------------------------------
    def summary(self, *, recording: str, check: dict[str, Any] | None = None) -> dict[str, Any]:
        """The ``report.json`` body (issue #5 keys, plus more)."""
        stages = {k: {"calls": n, "mean_ms": 1000 * t / n if n else None, "fps": n / t if t > 0 else None}
                  for k, (n, t) in sorted(self.stage_s.items())}
        det, mae, pct, extra = {}, {}, {}, {}
        for m in ("rgb", "thermal"):
            full = self.eval_detection[m].to_dict()
            d = full.get("detection", {})
            stage = stages.get(f"detect_{m}", {})
            det[m] = {"correct_rate": d.get("correct_rate"), "avg_score": d.get("average_score"),
                      "fps": stage.get("fps"), "frames_evaluated": d.get("frames"),
                      "visible_frames": d.get("visible_frames"),
                      "false_positives_per_1000_frames": d.get("false_positives_per_1000_frames"),
                      "segments": {k: (v.get("detection") or {}).get("correct_rate")
                                   for k, v in full.get("segments", {}).items()}}
        for s in ("rgb", "thermal", "fused"):
            d = self.eval_position[s].to_dict()
            mae[s], pct[s] = _axes(d, "mae_mm"), _axes(d, "pct_extent")
            extra[s] = d
        paper = {s: self.eval_paper[s].to_dict() for s in ("rgb", "thermal")}
        return {
            "recording": recording,
            "frames": dict(self.frames),
            "not_localized": {m: dict(v) for m, v in self.not_localized.items()},
            "detection": det,
            "position_mae_mm": mae,
            "position_pct": pct,
            "method": self.params.method,
            "verifier": {c: {"weights": self.params.thermal_verifier, "frames_withheld": self.unverified[c],
                             "trained_on": v.verifier.info.get("inputs")} for c, v in self.verifiers.items()},
            "check": check or {"passed": None, "problems": []},
            "position_detail": extra,
            "paper_method": {s: {"position_mae_mm": _axes(d, "mae_mm"), "position_pct": _axes(d, "pct_extent")}
                             for s, d in paper.items()},
            "stages": stages,
            "sync": _stats_dict(self.sync_stats),
            "evaluation": "VICON" if self.has_vicon else "skipped: the recording has no VICON stream",
            "truth": self.truth_summary(),
            "evaluation_not_made": self.evaluations_not_made(),
            "range_source": {m: {"lidar": v["lidar"], "camera": v["camera"], "lidar_refused": dict(v["lidar_refused"])}
                             for m, v in self.range_source.items() if m in self.cameras},
            "position_mae_mm_world": {s: _axes(extra[s], "mae_mm", frame="world") for s in extra},
            "axes_note": "Table IV's X, Y, Z are the paper's camera axes: X lateral, Y vertical, Z depth "
                         "(position_mae_mm_world has VICON's world axes; position_detail has both).",
        }


    def truth_summary(self) -> dict[str, dict[str, Any]]:
        """Per camera: which truth its detection figures were judged against, and on how many frames."""
        out = {}
        for cam in self.cameras:
            n = self.truth_frames[cam]
            source = TRUTH_BOXES if n[TRUTH_BOXES] else TRUTH_VICON if n[TRUTH_VICON] else None
            topic = self.source.contract.topic(TRUTH_ROLES[cam])
            what = {TRUTH_BOXES: f"the recording's truth boxes ({topic})",
                    TRUTH_VICON: f"the drone's VICON pose projected through the recorded calibration "
                                 f"({type(self.hulls[cam]).__name__})", None: "none"}[source]
            out[cam] = {"source": source, "description": what, "frames": n[source] if source else 0,
                        "frames_without_truth": n["none"]}
        return out

    def evaluations_not_made(self) -> list[str]:
        """One line per evaluation this run could not make, saying why (empty when all were made)."""
        c = self.source.contract
        lines = []
        vicon, rig = c.topic(Role.VICON_DRONE), c.topic(Role.VICON_RIG)
        for cam in self.cameras:
            if self.truth_frames[cam][TRUTH_BOXES] or self.truth_frames[cam][TRUTH_VICON]:
                continue
            if self.has_truth_boxes[cam]:
                why = f"no frame had a message on {c.topic(TRUTH_ROLES[cam])} at its stamp"
            elif not self.has_vicon:
                why = f"the recording has no truth boxes ({c.topic(TRUTH_ROLES[cam])}) and no VICON drone pose ({vicon})"
            elif not self.has_rig_pose:
                why = f"the recording has no truth boxes and no VICON rig pose ({rig}) to place the camera"
            elif cam not in self._calib:
                why = (f"the recording has no truth boxes and no calibration for the {cam} camera (expected "
                       f"CameraInfo on {c.topic(INFO_ROLES[cam])} and rig -> {CAMERA_FRAMES[cam]} in "
                       f"{c.topic(Role.TF_STATIC)}, found {'no CameraInfo' if c.topic(INFO_ROLES[cam]) not in self._roles else 'neither together'})")
            else:
                why = "no frame had a VICON pose at its time (no overlap, or gaps)"
            lines.append(f"{cam} detection not evaluated: {why}")
        for cam in self.cameras:
            if not self.has_vicon:
                lines.append(f"{cam} position not evaluated: the recording has no VICON drone pose ({vicon})")
            elif cam not in self._calib or not self.has_rig_pose:
                lines.append(f"{cam} position not estimated: "
                             + ("no VICON rig pose (" + rig + ") places the camera" if not self.has_rig_pose
                                else f"no calibration for the {cam} camera (CameraInfo on "
                                     f"{c.topic(INFO_ROLES[cam])} and rig -> {CAMERA_FRAMES[cam]} in "
                                     f"{c.topic(Role.TF_STATIC)})"))
        return lines


def _shrink(image: np.ndarray, reduce: int) -> np.ndarray:
    """``image`` at 1/reduce resolution (area average, the size ``IMREAD_REDUCED_*`` gives)."""
    import cv2

    h, w = image.shape[:2]
    return cv2.resize(image, (-(-w // reduce), -(-h // reduce)), interpolation=cv2.INTER_AREA)


def _touches_frame_edge(box_xyxy_px: np.ndarray, *, width_px: int, height_px: int) -> bool:
    """Whether a ``[x1, y1, x2, y2]`` px box touches the border of a ``width_px x height_px`` image."""
    x1, y1, x2, y2 = (float(v) for v in box_xyxy_px)
    return x1 <= 0 or y1 <= 0 or x2 >= width_px or y2 >= height_px


def _raw_scan(scan) -> LidarFrame:
    """A scan as points only (passthrough): every valid return, no clusters."""
    r = np.asarray(scan.ranges_m, np.float64)
    ok = np.isfinite(r)
    pts = scan.beam_directions()[ok] * r[ok, None]
    empty = LidarResult((), np.zeros(len(r), bool), ok, 0, False)
    return LidarFrame(scan.stamp_ns, pts, np.full(len(pts), -1), empty, np.zeros((0, 3)))


# Table IV's X, Y, Z are the camera's axes, as in the paper (its Z is the depth axis and carries the
# largest error): X = lateral (optical x, right), Y = vertical (optical y, down), Z = depth.
PAPER_AXES = {"x": "lateral", "y": "vertical", "z": "depth"}


def _axes(d: dict[str, Any], key: str, *, frame: str = "camera") -> dict[str, float | None]:
    """``{x, y, z}`` of one statistic (``mae_mm`` or ``pct_extent``) of an Evaluator dict.

    :param frame: ``"camera"`` (the paper's axes, :data:`PAPER_AXES`) or ``"world"`` (VICON x, y, z).
    """
    w = d.get("position_camera" if frame == "camera" else "position_world") or {}
    v = w.get({"mae_mm": "mae_mm", "pct_extent": "mae_pct_of_extent"}[key]) or {}
    names = PAPER_AXES if frame == "camera" else {a: a for a in "xyz"}
    return {ax: v.get(names[ax]) for ax in "xyz"}


def _stats_dict(stats: Any) -> dict[str, Any]:
    if stats is None:
        return {}
    return {k: dict(getattr(stats, k)) for k in ("frames", "without_scan", "without_pose", "without_iso", "without_truth")
            if hasattr(stats, k)}
