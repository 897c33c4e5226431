"""``uav-replay demo``: the built-in default, end to end.

Simulates ``recordings/demo.mcap`` on first use (a 40 s default flight: lit, then a dark segment
where ISO >= 6400 hands over to thermal), prints ``info`` and ``check``, runs every stage into
``recordings/demo.rrd`` + ``recordings/demo_report/``, prints the paper's tables and how to open
the files.
"""

from __future__ import annotations

import argparse
from pathlib import Path

DEMO_SECONDS = 40.0
DEMO_SEED = 2024


def register(subparsers) -> None:
    p = subparsers.add_parser("demo", help="simulate (first use), check and run the built-in demo recording",
                              description=__doc__.splitlines()[0])
    p.add_argument("--dir", default="recordings", help="where demo.mcap / demo.rrd / demo_report live")
    p.add_argument("--duration", type=float, default=DEMO_SECONDS, help="length of the simulated demo (first use)")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import json

    from uav_replay.cli import info as info_cmd
    from uav_replay.replay.check import check_recording
    from uav_replay.app.simulate import load_scenario, simulate_to_file
    from uav_replay.replay.source import open_source
    from uav_replay.app.session import RunOutputs, run_recording
    from uav_replay.outputs import write_error

    folder = Path(args.dir)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise write_error(folder, e) from None
    mcap = folder / "demo.mcap"
    if not mcap.exists():
        print(f"simulating {mcap} ({args.duration:.0f} s, seed {DEMO_SEED}; first use only)")
        from tqdm import tqdm

        bar = tqdm(total=args.duration, desc="simulate", disable=args.no_progress,
                   bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.1f}/{total:.1f} s rec [{elapsed}<{remaining}]")
        state = {"done": 0.0}

        def progress(t_s: float) -> None:
            t_s = min(t_s, args.duration)  # the last log times are past the duration (latency)
            if t_s - state["done"] >= 0.1:
                bar.update(t_s - state["done"])
                state["done"] = t_s

        try:
            simulate_to_file(mcap, load_scenario("default", None), seed=DEMO_SEED, duration_s=args.duration,
                             progress=progress)
            bar.update(max(0.0, args.duration - state["done"]))
        finally:
            bar.close()
    with open_source(mcap) as src:
        print(info_cmd.format_text(info_cmd.describe(src, str(mcap))))
        report = check_recording(src, recording=str(mcap))
    print(f"timestamp check: {'PASS' if report.passed else 'FAIL'} ({len(report.problems)} problems; "
          f"`uav-replay check {mcap}` for the full report)")
    out = folder / "demo.rrd"
    from uav_replay.app.runner import RunParams

    result = run_recording(mcap, params=RunParams(), outputs=RunOutputs(rrd=out, report_dir=folder / "demo_report"),
                           progress=not args.no_progress)
    print()
    md = (folder / "demo_report" / "report.md").read_text()
    start = md.find("## Table III")
    end = md.find("## More metrics")
    print(md[start:end if end > 0 else None].strip())
    print()
    print(result.summary_text())
    print(f"\nopen the review recording:  rerun {out}")
    return 0
