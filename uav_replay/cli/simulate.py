"""``uav-replay simulate``: write a simulated recording with known truth and clock faults."""

from __future__ import annotations

import argparse
import sys

from uav_replay.sim.scenario import PRESETS


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("simulate", help="write a simulated rig recording (MCAP)",
                              description="Simulate the sensor rig (RGB, thermal, lidar, VICON) into an MCAP file. "
                                          "Precedence: --scenario preset < --config TOML < --duration/--seed.")
    p.add_argument("-o", "--output", required=True, help="output .mcap path")
    p.add_argument("--duration", type=float, default=None, help="seconds of recording (default: scenario's, 60)")
    p.add_argument("--seed", type=int, default=0, help="random seed (noise, faults, flight perturbation)")
    p.add_argument("--scenario", default="default", help=f"preset: {', '.join(PRESETS)}")
    p.add_argument("--config", default=None, help="TOML file merged into the preset (see recordings/default.toml)")
    p.add_argument("--trajectory", default=None, help="fly a TUM or EuRoC ground-truth file instead")
    p.add_argument("--force", action="store_true", help="overwrite an existing output")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from uav_replay.errors import UsageError
    from uav_replay.app.simulate import load_scenario, load_trajectory, simulate_to_file

    if args.duration is not None and not args.duration > 0:
        raise UsageError(f"--duration: expected > 0 s, found {args.duration}")
    scenario = load_scenario(args.scenario, args.config)
    trajectory = load_trajectory(args.trajectory) if args.trajectory else None
    duration = scenario.duration_s if args.duration is None else args.duration
    bar = tqdm(total=duration, unit="s", unit_scale=False, desc="simulate", disable=args.no_progress,
               bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.1f}/{total:.1f} s rec [{elapsed}<{remaining}, "
                          "{rate_fmt}]", file=sys.stderr)
    state = {"done": 0.0}

    def progress(t_s: float) -> None:
        t = min(max(t_s, state["done"]), duration)
        if t - state["done"] >= 0.1:
            bar.update(t - state["done"])
            state["done"] = t

    try:
        result = simulate_to_file(args.output, scenario, seed=args.seed, duration_s=duration, trajectory=trajectory,
                                  force=args.force, progress=progress)
        bar.update(max(0.0, duration - state["done"]))
    finally:
        bar.close()
    print(f"wrote {result.path}: {result.messages} messages, {result.duration_s:.1f} s recording, "
          f"{result.size_bytes / 1e6:.1f} MB in {result.wall_s:.1f} s "
          f"({result.duration_s / max(result.wall_s, 1e-9):.2f} s recording per s)")
    return 0
