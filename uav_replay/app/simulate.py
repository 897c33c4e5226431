"""The file side of ``simulate``: read the TOML config and trajectory file, run the pure
generator (:func:`uav_replay.sim.simulate_messages`), write MCAP with the truth metadata.

Config precedence (lowest to highest): preset (``--scenario``), TOML file (``--config``),
command-line ``--duration`` / ``--seed``. Output goes to ``<path>.partial`` and is renamed on
success; an error or Ctrl-C removes the partial file and leaves any existing output untouched
(a full disk, a file size limit or a removed folder: exit 7, one line with the path and cause).
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from uav_replay.app.config import read_toml
from uav_replay.errors import OutputWriteError, SimError
from uav_replay.replay.writer import RecordingWriter
from uav_replay.schemas.contract import TRUTH_METADATA_NAME
from uav_replay.sim import simulate_messages
from uav_replay.sim.scenario import Scenario, from_dict, scenario_preset
from uav_replay.sim.trajectory import Trajectory, trajectory_from_samples


@dataclass(frozen=True, slots=True)
class SimulateResult:
    """What a simulation wrote: path, message count, seconds of recording, wall seconds, bytes."""

    path: Path
    messages: int
    duration_s: float
    wall_s: float
    size_bytes: int
    truth: dict[str, Any]


def load_scenario(name: str = "default", config: str | os.PathLike | None = None) -> Scenario:
    """Preset ``name`` merged with the TOML file ``config`` (its ``name`` key may pick the preset).

    :raises UsageError: unknown scenario, unreadable or invalid TOML, unknown keys, bad values.
    """
    base = scenario_preset(name)
    if config is None:
        return base
    path = Path(config)
    data = read_toml(path, what="config")
    if "name" in data and data["name"] != name and name == "default":
        base = scenario_preset(str(data["name"]))
    return from_dict(data, base=base)


def load_trajectory(path: str | os.PathLike) -> Trajectory:
    """A TUM (``t x y z qx qy qz qw``, space separated) or EuRoC ground-truth CSV
    (``#timestamp [ns], p_x, p_y, p_z, q_w, q_x, q_y, q_z, ...``) file.

    :raises SimError: unreadable file or no parsable rows.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8", errors="strict")
    except (OSError, UnicodeDecodeError) as e:
        raise SimError(f"cannot read trajectory {p}: {getattr(e, 'strerror', None) or e}") from None
    rows = [ln.strip() for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith(("#", "%", "//"))]
    if not rows:
        raise SimError(f"trajectory {p}: expected TUM or EuRoC rows, found none")
    csv = "," in rows[0]
    fields = [r.split(",") if csv else r.split() for r in rows]
    try:
        data = np.array([[float(v) for v in f] for f in fields], np.float64)
    except ValueError:
        # EuRoC files may carry a header without '#'; retry without the first row.
        fields = fields[1:]
        try:
            data = np.array([[float(v) for v in f] for f in fields], np.float64)
        except ValueError as e:
            raise SimError(f"trajectory {p}: expected numeric TUM or EuRoC rows, found {e}") from None
    if data.ndim != 2 or len(data) == 0 or data.shape[1] < 8:
        found = data.shape[-1] if data.ndim == 2 else 0
        raise SimError(f"trajectory {p}: expected >= 8 columns (t, xyz, quaternion), found {found}")
    if csv:  # EuRoC: integer ns timestamps (too large for float64 ns precision), quaternion w x y z
        try:
            ns = np.array([int(f[0]) for f in fields], np.int64)
            t = (ns - ns[0]) * 1e-9
        except ValueError:
            t = (data[:, 0] - data[0, 0]) * 1e-9
        q = data[:, [5, 6, 7, 4]]
    else:    # TUM: s timestamps, quaternion x y z w
        t = data[:, 0]
        q = data[:, 4:8]
    return trajectory_from_samples(t, data[:, 1:4], q, source=p.name)


def simulate_to_file(path: str | os.PathLike, scenario: Scenario, *, seed: int = 0, duration_s: float | None = None,
                     trajectory: Trajectory | None = None, force: bool = False,
                     progress: Callable[[float], None] | None = None, workers: int = 2) -> SimulateResult:
    """Simulate and write one recording.

    :param workers: image render threads (the bytes written do not depend on it).
    :param progress: called with seconds of recording done (by log time) after each message.
    :raises OutputExistsError: ``path`` exists and not ``force``.
    :raises OutputBusyError: another process is writing ``path``.
    :raises OutputWriteError: the file system refused a write (the ``.partial`` is removed).
    """
    start = time.perf_counter()
    writer = RecordingWriter(path, force=force)  # first: an existing, busy or unwritable output fails at once
    try:
        run = simulate_messages(scenario, seed=seed, duration_s=duration_s, trajectory=trajectory, workers=workers)
        t0 = run.t0_ns
        for m in run:
            writer.write(m.role, m.record, log_time_ns=m.log_time_ns)
            if progress is not None:
                progress((m.log_time_ns - t0) / 1e9)
        truth = run.truth()
        writer.add_json_metadata(TRUTH_METADATA_NAME, truth)
        final = writer.close()
    except OutputWriteError as e:  # full disk, size limit, folder removed: say what is left
        left = writer.abort()
        raise OutputWriteError(f"{e}; {left}") from None
    except BaseException:
        writer.abort()
        raise
    return SimulateResult(final, writer.count, run.duration_s, time.perf_counter() - start, final.stat().st_size, truth)
