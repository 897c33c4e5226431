"""``uav-replay`` entry point: one parser, one ``main()`` that maps errors to exit codes.

Each command lives in its own module under ``uav_replay.cli`` exposing ``register(subparsers)``
(adds its parser and sets ``func``) and a ``run(args) -> int``. Modules are imported lazily by
name so ``uav-replay info`` never pays for torch or rerun.

Exit codes (README "Exit codes"): 0 ok; 1 check failed / internal error; 2 bad arguments or
unusable input; 3 lossy recovery; 4 output exists (use --force); 5 a required stream is missing;
6 detector weights unusable; 130 interrupted (Ctrl-C / SIGTERM).
"""

from __future__ import annotations

import argparse
import importlib
import logging
import signal
import sys

from uav_replay import __version__
from uav_replay.errors import EXIT_INTERRUPTED, UavReplayError

COMMANDS = {
    "demo": "uav_replay.cli.demo",
    "simulate": "uav_replay.cli.simulate",
    "info": "uav_replay.cli.info",
    "check": "uav_replay.cli.check",
    "run": "uav_replay.cli.run",
    "frame": "uav_replay.cli.frame",
    "train": "uav_replay.cli.train",
    "recover": "uav_replay.cli.recover",
    "batch": "uav_replay.cli.batch",
}

log = logging.getLogger("uav_replay")



def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The whole parser; ``only`` limits it to one command's module (faster start-up)."""
    parser = argparse.ArgumentParser(prog="uav-replay", description="Replay synchronised MCAP recordings of a UAV sensor rig through perception into Rerun.")
    parser.add_argument("--version", action="version", version=f"uav-replay {__version__}")
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, module in COMMANDS.items():
        if only is not None and name != only:
            sub.add_parser(name, add_help=False)
            continue
        try:
            mod = importlib.import_module(module)
        except ModuleNotFoundError as e:
            if e.name != module:
                raise
            continue  # command not built yet
        mod.register(sub)
    return parser


def _sigterm(signum, frame):  # turn SIGTERM into the same path as Ctrl-C
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    only = next((a for a in argv if not a.startswith("-")), None)
    parser = build_parser(only if only in COMMANDS else None)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO, format="%(levelname)s: %(message)s")
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    previous = signal.signal(signal.SIGTERM, _sigterm)
    try:
        return int(args.func(args) or 0)
    except UavReplayError as e:
        print(f"uav-replay {args.command}: error: {e}", file=sys.stderr)
        return e.exit_code
    except KeyboardInterrupt:
        print(f"uav-replay {args.command}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:
        return 0
    finally:  # a SIGTERM after the work is done must not become a KeyboardInterrupt in the shutdown
        if previous is not None:  # None: the previous handler was not installed from Python
            signal.signal(signal.SIGTERM, previous)


if __name__ == "__main__":
    sys.exit(main())
