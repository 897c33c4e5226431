"""``uav-replay`` entry point: one parser, one ``main()`` that maps errors to exit codes.

Each command lives in its own module under ``uav_replay.cli`` exposing ``register(subparsers)``
(adds its parser and sets ``func``) and a ``run(args) -> int``. Modules are imported lazily by
name so ``uav-replay info`` never pays for torch or rerun.

Exit codes (README "Exit codes"): 0 ok; 1 check failed / internal error; 2 bad arguments or
unusable input; 3 lossy recovery; 4 output exists (use --force); 5 a required stream is missing;
6 detector weights unusable; 7 an output could not be written (full disk, folder removed,
permission denied, file size limit); 8 another process is writing the same output;
130 interrupted (Ctrl-C / SIGTERM).

Ending is bounded (issue #20): a signal arms a deadline (``INTERRUPT_GRACE_S``) after which the
process ends with one line even if the main thread is stuck in native code (the signal is seen
through ``signal.set_wakeup_fd``, which the C handler writes whatever the main thread does), and a
process holding a failed Rerun sink ends with ``os._exit`` (rerun-sdk 0.41 would block forever
dropping it at shutdown). SIGXFSZ is ignored so that a file size limit is a write error (EFBIG)
with a message, not a core dump.
"""

from __future__ import annotations

import argparse
import errno
import importlib
import logging
import os
import signal
import sys
import _thread
import threading
import time

from uav_replay import __version__
from uav_replay.errors import EXIT_INTERRUPTED, OutputWriteError, UavReplayError
from uav_replay.outputs import cause_text, hard_exit, open_partials, set_exit_prefix

INTERRUPT_GRACE_S = 8.0  # from Ctrl-C / SIGTERM to the end of the process, whatever it is doing
# errno of an OSError that reached main() uncaught and is still an output fault, not a bug
_WRITE_ERRNOS = (errno.ENOSPC, errno.EDQUOT, errno.EFBIG, errno.EROFS)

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


def _arm_interrupt_deadline(command: str):
    """After the first SIGINT / SIGTERM, end the process within ``INTERRUPT_GRACE_S`` whatever it
    does; returns a function that disarms it (None where signals cannot be watched: not the main thread)."""
    r, w = os.pipe()
    os.set_blocking(w, False)
    try:
        previous = signal.set_wakeup_fd(w, warn_on_full_buffer=False)
    except ValueError:  # not the main thread
        os.close(r)
        os.close(w)
        return None

    def watch() -> None:
        try:
            while True:
                data = os.read(r, 64)
                if not data:
                    return  # disarmed
                if signal.SIGINT in data or signal.SIGTERM in data:
                    break
        except OSError:
            return
        finally:
            os.close(r)
        time.sleep(INTERRUPT_GRACE_S)
        left = ", ".join(map(str, open_partials())) or "no partial file"
        hard_exit(f"interrupted; the outputs could not be finished within {INTERRUPT_GRACE_S:.0f} s of the "
                  f"signal (left incomplete: {left})", EXIT_INTERRUPTED)

    threading.Thread(target=watch, name="uav-replay-interrupt-deadline", daemon=True).start()

    def disarm() -> None:
        signal.set_wakeup_fd(previous)
        os.close(w)  # the watch thread's read returns b"" and it ends

    return disarm


def _unraisable(u) -> None:
    """``sys.unraisablehook``: a Ctrl-C / SIGTERM that lands in a finalizer (a generator closed
    while an error unwinds) would print "Exception ignored in ..." with a traceback and be lost;
    it is delivered again to the main thread instead, once this hook has returned. Other ignored
    errors: one line."""
    _in_hook[0] += 1
    try:
        if u.exc_type is not None and issubclass(u.exc_type, KeyboardInterrupt):
            if _in_command[0]:  # after the command the process is ending anyway: nothing to stop
                threading.Thread(target=_interrupt_main_after_hook, name="uav-replay-reinterrupt", daemon=True).start()
            return
        print(f"uav-replay: warning: ignored {getattr(u.exc_type, '__name__', 'error')} in {u.object!r}: "
              f"{u.exc_value}", file=sys.stderr)
    finally:
        _in_hook[0] -= 1


def _interrupt_main_after_hook() -> None:
    """``_thread.interrupt_main()`` once no hook runs. Called from the hook itself (the main thread),
    it raised there at once: "Exception ignored in sys.unraisablehook" and a traceback, the
    interrupt lost (measured: simulate, SIGTERM as its disk filled, 1 run in 9)."""
    while _in_hook[0]:
        time.sleep(0.001)
    time.sleep(0.005)  # the hook's last instructions after its counter went down
    if _in_command[0]:  # the command may have ended meanwhile (its error is then the one line)
        _thread.interrupt_main()


def _sink_abandoned() -> bool:
    rrd = sys.modules.get("uav_replay.viz.rrd")  # loaded only by commands that write a .rrd
    return rrd is not None and rrd.abandoned()


_in_command = [False]  # a command's function is running (an interrupt lost in a finalizer is re-raised)
_in_hook = [0]  # _unraisable calls under way


def _run_command(args: argparse.Namespace) -> int | None:
    """The command's function; once it has returned or raised, no interrupt is re-raised."""
    try:
        return args.func(args)
    finally:
        _in_command[0] = False


def main(argv: list[str] | None = None) -> int:
    try:
        return _main(argv)
    except KeyboardInterrupt:  # a second Ctrl-C / SIGTERM while the command was ending
        print("uav-replay: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


def _main(argv: list[str] | None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    only = next((a for a in argv if not a.startswith("-")), None)
    parser = build_parser(only if only in COMMANDS else None)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO, format="%(levelname)s: %(message)s")
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    set_exit_prefix(f"uav-replay {args.command}: ")
    # The Rerun SDK's own log would add its lines to ours for every fault we report (``Failed to
    # write ... os error 28``, ``Sender has been blocked ...``); RUST_LOG=warn shows them again.
    os.environ.setdefault("RUST_LOG", "off")
    previous = signal.signal(signal.SIGTERM, _sigterm)
    previous_xfsz = signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a file size limit: EFBIG, not a core dump
    disarm = _arm_interrupt_deadline(args.command)
    previous_unraisable, sys.unraisablehook = sys.unraisablehook, _unraisable
    code = 1
    _in_command[0] = True
    try:
        code = int(_run_command(args) or 0)
    except UavReplayError as e:
        print(f"uav-replay {args.command}: error: {e}", file=sys.stderr)
        code = e.exit_code
    except KeyboardInterrupt:
        print(f"uav-replay {args.command}: interrupted", file=sys.stderr)
        code = EXIT_INTERRUPTED
    except BrokenPipeError:
        code = 0
    except OSError as e:  # a write fault no command turned into OutputWriteError: still one line
        if e.errno not in _WRITE_ERRNOS:
            raise
        where = e.filename or "an output"
        print(f"uav-replay {args.command}: error: cannot write {where}: {cause_text(e, where)}", file=sys.stderr)
        code = OutputWriteError.exit_code
    finally:  # a SIGTERM after the work is done must not become a KeyboardInterrupt in the shutdown
        _in_command[0] = False
        if previous is not None:  # None: the previous handler was not installed from Python
            signal.signal(signal.SIGTERM, previous)
        signal.signal(signal.SIGXFSZ, previous_xfsz)
        sys.unraisablehook = previous_unraisable
        if disarm is not None:
            disarm()
    if _sink_abandoned():  # the interpreter's shutdown would block forever dropping it
        hard_exit_quietly(code)
    return code


def hard_exit_quietly(code: int) -> None:
    """End now with ``code``; everything to say was said."""
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except Exception:  # noqa: BLE001 - ending regardless
            pass
    os._exit(code)


if __name__ == "__main__":
    sys.exit(main())
