"""``uav-replay check RECORDING [--json] [--config FILE] [--fail-on KINDS] [--motion]``: timestamp alignment.

``--motion`` adds each sensor's clock offset to VICON estimated from the drone's motion (the
detected track matched against the projected truth over lags of -200..+200 ms), with its
precision; RGB is included when detector weights exist.

Exit 0 when every threshold holds, 1 when some do not (each problem on its own line with its
time), 2 for unusable input (missing / unreadable recording, bad config).
"""

from __future__ import annotations

import argparse
import json
import math
import sys

from uav_replay.errors import EXIT_CHECK_FAILED, EXIT_OK, UsageError


def register(subparsers) -> None:
    p = subparsers.add_parser("check", help="report whether the streams' timestamps line up",
                              description=__doc__.splitlines()[0])
    p.add_argument("recording", nargs="+", help="MCAP file(s) or a rosbag2 folder")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.add_argument("--config", help="TOML config ([topics], [clock.<sensor>], [check], [sync])")
    p.add_argument("--fail-on", help="comma-separated problem kinds that fail the check "
                                     "(e.g. gap,duplicate,backwards), 'all' or 'none'; default: config, else all "
                                     "but missing/no_stamp")
    p.add_argument("--motion", action="store_true",
                   help="also estimate each sensor's offset to VICON from the drone's motion (runs the thermal "
                        "detector; slower)")
    p.add_argument("--weights", help="with --motion: RGB detector weights (default: the shipped ones, if present)")
    p.set_defaults(func=run)


def _shipped_rgb_weights() -> bool:
    from importlib import resources

    return (resources.files("uav_replay.pipeline") / "weights" / "rgb_detector.pt").is_file()


def _fail_on(text: str | None) -> tuple[str, ...] | None:
    from uav_replay.replay.check import PROBLEM_KINDS

    if text is None:
        return None
    if text == "all":
        return PROBLEM_KINDS
    if text == "none":
        return ()
    kinds = tuple(k.strip() for k in text.split(",") if k.strip())
    bad = [k for k in kinds if k not in PROBLEM_KINDS]
    if bad:
        raise UsageError(f"--fail-on: unknown kind {bad[0]!r}; expected any of {', '.join(PROBLEM_KINDS)}")
    return kinds


def _fmt(v: float | None, spec: str) -> str:
    return "-" if v is None or not math.isfinite(v) else format(v, spec)


def _print_text(report) -> None:
    print(f"{report.recording}: {report.duration_s:.3f} s, {len(report.streams)} streams")
    print(f"{'topic':<28} {'count':>6} {'nom Hz':>7} {'Hz':>8} {'jit p99':>8} {'gaps':>4} {'drops':>5} "
          f"{'dup':>4} {'back':>4} {'lat med':>8} {'offset':>9} {'drift':>8}")
    for topic, s in report.streams.items():
        print(f"{topic:<28} {s.count:>6} {_fmt(s.nominal_hz, 'g'):>7} {_fmt(s.rate_hz, '.3f'):>8} "
              f"{_fmt(s.jitter_p99_ms, '.2f'):>8} {len(s.gaps):>4} {s.drops:>5} {s.duplicates:>4} {s.backwards:>4} "
              f"{_fmt(s.latency_ms[1], '.2f'):>8} {_fmt(s.offset_ms, '+.3f'):>9} {_fmt(s.drift_ppm, '+.2f'):>8}")
    print("(ms; offset to VICON assumes equal latency floors unless configured; drift in ppm)")
    for topic, s in report.streams.items():
        if s.drift_note:
            print(f"note drift      {topic}: {s.drift_note}")
    for p in report.problems:
        print(p.line())
    print("PASS" if report.passed else "FAIL")


def run(args: argparse.Namespace) -> int:
    from uav_replay.replay.check import check_recording
    from uav_replay.app.config import check_params, load_config
    from uav_replay.replay.source import open_source

    config = load_config(args.config)
    params = check_params(config, cli={"fail_on": _fail_on(args.fail_on)})
    paths = args.recording if len(args.recording) > 1 else args.recording[0]
    name = ", ".join(args.recording)
    with open_source(paths, contract=config.contract) as src:
        report = check_recording(src, params=params, contract=config.contract, recording=name)
        motion = None
        if args.motion:
            from uav_replay.app.offsets import motion_offsets

            sensors, detector = ("thermal", "lidar"), None
            if args.weights or _shipped_rgb_weights():  # the RGB detector (imports torch: seconds)
                from uav_replay.app.weights import load_detector

                sensors, detector = ("rgb",) + sensors, load_detector(args.weights)
            motion = motion_offsets(src, sensors=sensors, detector=detector)
        warnings = list(src.warnings)
    for w in warnings:
        print(f"uav-replay check: warning: {w}", file=sys.stderr)
    if args.json:
        body = report.to_json()
        if motion is not None:
            body["motion_offsets"] = {k: {"ok": m.ok, "offset_ms": m.offset_ns / 1e6 if m.ok else None,
                                          "precision_ms": m.precision_ns / 1e6 if m.ok else None,
                                          "samples": m.samples, "inliers": m.inliers, "at_bound": m.at_bound,
                                          "reason": m.reason} for k, m in motion.items()}
        json.dump(body, sys.stdout, indent=1)
        print()
    else:
        _print_text(report)
        if motion is not None:
            print("motion-based offset to VICON (sensor stamp - capture):")
            for k, m in motion.items():
                if m.ok:
                    print(f"  {k:<8} {m.offset_ns / 1e6:+8.2f} ms +- {m.precision_ns / 1e6:.2f} ms "
                          f"({m.inliers}/{m.samples} samples{', AT SEARCH BOUND' if m.at_bound else ''})")
                else:
                    print(f"  {k:<8} -  ({m.reason})")
    return EXIT_OK if report.passed else EXIT_CHECK_FAILED
