#!/usr/bin/env python3
"""Screenshots of the demo review recording in the real Rerun viewer, for the README.

    .venv/bin/python scripts/screenshots.py [recordings/demo.rrd] [--out docs]

Needs the headless viewer tool of the shared workspace (``../shared/tools/rrd_shot.py``, which runs
Rerun on Mesa's software Vulkan: ``apt-get install mesa-vulkan-drivers libvulkan1``). Writes
``review_lit.png`` (a lit RGB frame), ``review_dark.png`` (in the dark segment, thermal in charge)
and ``review_3d.png`` (the 3D view alone: truth and estimated trajectories, lidar clusters),
downscaled to 1600 px wide to keep the repository small.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import cv2

REPO = Path(__file__).resolve().parents[1]
SHOT = REPO.parent / "shared" / "tools" / "rrd_shot.py"

# Fractions of the demo's timeline: the default scenario's dark segment is [0.55, 0.75] of it.
SHOTS = {"review_lit": (0.18, None), "review_dark": (0.66, None), "review_3d": (0.5, "World (VICON)")}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("rrd", nargs="?", default=str(REPO / "recordings" / "demo.rrd"))
    ap.add_argument("--out", default=str(REPO / "docs"))
    ap.add_argument("--width", type=int, default=1600)
    a = ap.parse_args()
    env = dict(os.environ, HOME=tempfile.mkdtemp())
    rerun = Path(sys.executable).parent / "rerun"
    subprocess.run([str(rerun), "analytics", "disable"], env=env, capture_output=True)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    for name, (frac, view) in SHOTS.items():
        raw = Path(tempfile.mkdtemp()) / f"{name}.png"
        cmd = [sys.executable, str(SHOT), a.rrd, str(raw), "--time-frac", str(frac), "--settle-timeout", "120",
               "--timeline", "time"]
        if view:
            cmd += ["--view", view, "--size", "1000x700"]
        subprocess.run(cmd, env=env, check=True, timeout=400)
        img = cv2.imread(str(raw))
        scale = a.width / img.shape[1]
        if scale < 1:
            img = cv2.resize(img, (a.width, round(img.shape[0] * scale)), interpolation=cv2.INTER_AREA)
        cv2.imwrite(str(out / f"{name}.png"), img, [cv2.IMWRITE_PNG_COMPRESSION, 9])
        print(f"wrote {out / (name + '.png')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
