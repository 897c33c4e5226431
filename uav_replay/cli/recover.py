"""``uav-replay recover IN -o OUT [--force]``: write a repaired, re-indexed copy of a recording.

Exit 0: everything was recovered; 3: the copy is lossy (some input was unreadable; each loss is
printed); 1: nothing was recovered (no output written); 130: interrupted (Ctrl-C / SIGTERM; the
``OUT.partial`` is removed, nothing is written). IN is never modified; OUT is written as
``OUT.partial`` and renamed when complete.
"""

from __future__ import annotations

import argparse
import sys

from uav_replay.errors import EXIT_INTERRUPTED, EXIT_OK, EXIT_RECOVER_LOSSY, ReplayError
from uav_replay.outputs import partial_path

EXIT_NOTHING = 1


def register(subparsers) -> None:
    p = subparsers.add_parser("recover", help="write a repaired, re-indexed copy of a damaged recording",
                              description=__doc__.splitlines()[0])
    p.add_argument("recording", nargs="+", help="MCAP file(s) or a rosbag2 folder")
    p.add_argument("-o", "--output", required=True, help="output .mcap")
    p.add_argument("--force", action="store_true", help="overwrite an existing output")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from uav_replay.replay.recover import recover

    paths = args.recording if len(args.recording) > 1 else args.recording[0]
    if not all(Path(p).exists() for p in args.recording):
        missing = next(p for p in args.recording if not Path(p).exists())
        raise ReplayError(f"expected a recording at {missing}, found nothing")
    try:
        result = recover(paths, args.output, force=args.force)
    except ReplayError as e:  # present but unreadable as MCAP: nothing to recover
        print(f"uav-replay recover: error: {e}; nothing recovered", file=sys.stderr)
        return EXIT_NOTHING
    except KeyboardInterrupt:  # Ctrl-C / SIGTERM: recover() removed its .partial; say so
        partial = partial_path(args.output)
        left = f"{partial} left incomplete" if partial.exists() else f"{partial} removed"
        print(f"uav-replay recover: interrupted; {left}", file=sys.stderr)
        return EXIT_INTERRUPTED
    for line in result.summary_lines():
        if not line.startswith("warning:"):  # warnings were logged to stderr as they were found
            print(line)
    if result.nothing:
        print("uav-replay recover: error: no message could be recovered; nothing written", file=sys.stderr)
        return EXIT_NOTHING
    return EXIT_RECOVER_LOSSY if result.lossy else EXIT_OK
