"""``uav-replay train``: train the RGB detector from recordings, labelled clips and image folders.

Labels come from :mod:`uav_replay.app.labels` (VICON projected for recordings, the Svanström
layout's CSV boxes for clip folders, YOLO or VOC for image folders); ``--sim-frames N`` adds N
frames of the simulator's randomised training appearance family (:mod:`uav_replay.sim.appearance`:
never its held-out halls and drones). The loop is :func:`uav_replay.pipeline.rgb_train.train_detector`.

``--init [WEIGHTS]`` fine-tunes (the shipped weights when no file is named) instead of starting
from scratch: the architecture comes from that file, the defaults become ``--steps 300 --lr
4e-4`` (about 5 min on this 2-core CPU at 0.85 s/step, more when it is shared). The weights are
written atomically (temporary file + rename); a checkpoint ``WEIGHTS.pt.checkpoint`` is kept
every ``--checkpoint-every`` steps while training and removed at the end. ``WEIGHTS.pt.partial``
is locked while training (a second ``train`` into the same file is refused, exit 8); an output
that cannot be written, or a file system with too little room for the weights, is exit 7 before
any training.
"""

from __future__ import annotations

import argparse
import logging
import time
from pathlib import Path

from uav_replay.errors import OutputExistsError, OutputWriteError, UsageError
from uav_replay.outputs import PartialLock, atomic_save, check_writable, free_bytes, mount_point, write_error

log = logging.getLogger("uav_replay")

INIT_STEPS = 300  # fine-tuning default: ~5 min at 0.85 s/step on 2 idle cores
INIT_LR = 4e-4


def register(subparsers: argparse._SubParsersAction) -> None:
    from uav_replay.pipeline.rgb_train import TrainParams

    d = TrainParams()
    p = subparsers.add_parser("train", help="train the RGB drone detector",
                              description=__doc__.splitlines()[0])
    p.add_argument("inputs", nargs="*", metavar="RECORDING_OR_FOLDER",
                   help=".mcap recordings (labels from VICON), Svanström-layout clip folders (their training "
                        "split) or folders of YOLO/VOC-labelled images")
    p.add_argument("-o", "--output", required=True, type=Path, help="weights file to write (.pt)")
    p.add_argument("--init", nargs="?", const="shipped", default=None, metavar="WEIGHTS",
                   help="fine-tune from these weights (no value: the shipped ones) instead of from scratch")
    p.add_argument("--steps", type=int, default=None,
                   help=f"optimiser steps (default {d.steps}; {INIT_STEPS} with --init)")
    p.add_argument("--seed", type=int, default=d.seed, help=f"random seed (default {d.seed})")
    p.add_argument("--batch", type=int, default=None,
                   help=f"images (patches with --verifier) per step (default {d.batch_size}; 128 with --verifier)")
    p.add_argument("--lr", type=float, default=None, help=f"peak learning rate (default {d.lr}; {INIT_LR} with --init)")
    p.add_argument("--every-n", type=int, default=3, help="use every n-th camera frame of a recording (default 3)")
    p.add_argument("--modality", choices=("visible", "thermal"), default="visible",
                   help="which clips of a Svanström-layout folder (default visible)")
    p.add_argument("--clip-every", type=int, default=3, help="use every n-th frame of a clip (default 3)")
    p.add_argument("--sim-frames", type=int, default=0, metavar="N",
                   help="add N frames of the simulator's randomised training family (default 0)")
    p.add_argument("--device", choices=("auto", "cpu", "cuda"), default="auto",
                   help="auto: CUDA when available, else CPU")
    p.add_argument("--checkpoint-every", type=int, default=250, metavar="N",
                   help="write WEIGHTS.checkpoint every N steps (0: never; default 250)")
    p.add_argument("--verifier", action="store_true",
                   help="train the crop verifier of --modality (second stage: drone or not) from the training "
                        "clips of Svanström-layout folders, instead of the RGB detector")
    p.add_argument("--force", action="store_true", help="overwrite the output file")
    p.set_defaults(func=run)


# Room the weights need before any work: the shipped ones are 3.2 MB (a checkpoint and the final
# file exist side by side for a moment), so less than this free fails at once, not after training.
MIN_FREE_BYTES = 16_000_000


def _save(payload: dict, path: Path) -> None:
    """``torch.save`` under a temporary name, renamed when complete.

    :raises OutputWriteError: the file could not be written (torch says only ``RuntimeError``:
        the cause is found on the file system); nothing is left under either name.
    """
    import torch

    atomic_save(path, lambda tmp: torch.save(payload, tmp))


def run(args: argparse.Namespace) -> int:
    from uav_replay.pipeline.rgb_train import TrainParams

    if args.verifier:
        from uav_replay.pipeline.verify_train import VerifierTrainParams

        d = VerifierTrainParams()
        if args.init is not None or args.sim_frames:
            raise UsageError("expected no --init or --sim-frames with --verifier (it trains from clips), found them")
        steps = args.steps if args.steps is not None else d.steps
        lr = args.lr if args.lr is not None else d.lr
        args.batch = args.batch if args.batch is not None else d.batch
    else:
        d = TrainParams()
        steps = args.steps if args.steps is not None else (INIT_STEPS if args.init else d.steps)
        lr = args.lr if args.lr is not None else (INIT_LR if args.init else d.lr)
        args.batch = args.batch if args.batch is not None else d.batch_size
    out: Path = args.output
    if out.exists() and not args.force:
        raise OutputExistsError(f"{out} exists; pass --force to overwrite it")
    if steps < 1 or args.batch < 1 or args.every_n < 1 or args.clip_every < 1 or args.sim_frames < 0:
        raise UsageError(f"expected --steps, --batch, --every-n, --clip-every >= 1 and --sim-frames >= 0, found "
                         f"{steps}, {args.batch}, {args.every_n}, {args.clip_every}, {args.sim_frames}")
    if not args.inputs and not args.sim_frames:
        raise UsageError("expected recordings, folders or --sim-frames N, found none")
    for p in args.inputs:
        if not Path(p).exists():
            raise UsageError(f"expected a recording or a folder at {p}, found nothing")
    if args.verifier:
        from uav_replay.app.labels import is_clip_folder

        for p in args.inputs:
            rec = Path(p).suffix == ".mcap" and Path(p).is_file()
            if not is_clip_folder(Path(p)) and not rec:
                raise UsageError(f"expected a Svanström-layout clip folder or a .mcap recording with truth for "
                                 f"--verifier, found {p}")
    init = None
    if args.init is not None:
        from uav_replay.app.weights import load_detector

        init = load_detector(None if args.init == "shipped" else args.init)  # PipelineError (exit 6) if not ours
    check_writable(out)
    free = free_bytes(out.parent if out.parent.exists() else Path("."))
    if free is not None and free < MIN_FREE_BYTES:
        raise OutputWriteError(f"cannot write {out}: no space left on {mount_point(out)} (expected >= "
                               f"{MIN_FREE_BYTES / 1e6:.0f} MB free for the weights, found {free / 1e6:.1f} MB)")
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise write_error(out.parent, e) from None
    lock = PartialLock(out)  # held while training: a second `train -o` the same file is refused
    watch = _FolderWatch(lock)
    try:
        if args.verifier:
            return _train_verifier(args, out, lock, steps=steps, lr=lr)
        return _train(args, out, lock, steps=steps, lr=lr, init=init)
    except KeyboardInterrupt:
        if watch.cause is None:
            raise
        raise OutputWriteError(f"cannot write {out}: {watch.cause}") from None
    except OutputWriteError as e:
        ckpt = out.with_name(out.name + ".checkpoint")
        kept = f"; the last checkpoint is complete: {ckpt}" if ckpt.is_file() else ""
        raise OutputWriteError(f"{e}{kept}") from None
    finally:
        watch.stop.set()
        lock.discard()  # the lock's own empty OUT.partial


class _FolderWatch:
    """Interrupts training (``_thread.interrupt_main``) when the output's folder goes: a step
    takes 0.7 s on 2 idle cores and 20 s on loaded ones, too long to wait for the next check."""

    def __init__(self, lock: PartialLock, *, every_s: float = 0.5) -> None:
        import threading

        self.cause: str | None = None
        self.stop = threading.Event()

        def run() -> None:
            import _thread

            while not self.stop.wait(every_s):
                gone = lock.gone()
                if gone is not None:
                    self.cause = gone
                    _thread.interrupt_main()
                    return

        threading.Thread(target=run, name="uav-replay-train-folder", daemon=True).start()


def _gone(lock: PartialLock) -> None:
    """Stop as soon as the output's folder is removed (the weights are written only at the end)."""
    gone = lock.gone()
    if gone is not None:
        raise OutputWriteError(f"cannot write {lock.path}: {gone}")


def _train(args: argparse.Namespace, out: Path, lock: PartialLock, *, steps: int, lr: float, init) -> int:
    """:param init: the detector fine-tuning starts from (``--init``), None: from scratch."""
    from dataclasses import asdict

    import numpy as np
    from tqdm import tqdm

    from uav_replay.pipeline.rgb import RgbArch, make_weights_payload
    from uav_replay.pipeline.rgb_train import TrainParams, train_detector
    from uav_replay.app.labels import LabelParams, iter_labels

    d = TrainParams()

    import torch

    device = ("cuda" if torch.cuda.is_available() else "cpu") if args.device == "auto" else args.device
    if device == "cuda" and not torch.cuda.is_available():
        raise UsageError("expected a CUDA device for --device cuda, found none")

    t_start = time.monotonic()
    samples = []
    stats: dict = {}
    with tqdm(desc="labels", unit="frame", dynamic_ncols=True) as bar:
        for fr in iter_labels(args.inputs, params=LabelParams(every_n=args.every_n, clip_every=args.clip_every),
                              modality=args.modality, stats=stats):
            samples.append(fr.to_sample())
            bar.update(1)
            if len(samples) % 10 == 0:
                _gone(lock)
    for path, st in stats.items():
        print(f"{Path(path).name}: {st.summary()}")
    if args.sim_frames:
        from uav_replay.sim.appearance import TRAIN_FAMILY, render_family_samples

        with tqdm(total=args.sim_frames, desc="sim frames", unit="frame", dynamic_ncols=True) as bar:
            for i in range(0, args.sim_frames, 50):
                n = min(50, args.sim_frames - i)
                samples += render_family_samples(TRAIN_FAMILY, n=n, seed=args.seed * 1_000_003 + i)
                bar.update(n)
    n_pos = sum(len(s.boxes_xyxy_px) > 0 for s in samples)
    n_dark = sum(s.dark for s in samples)
    mb = sum(len(s.image) for s in samples if isinstance(s.image, bytes)) / 1e6
    print(f"{len(samples)} labelled frames: {n_pos} with the drone, {len(samples) - n_pos} negatives "
          f"({n_dark} dark), {mb:.0f} MB encoded")
    if n_pos == 0:
        raise UsageError(f"expected labelled frames with the drone in {', '.join(map(str, args.inputs))}, found none")

    warmup = min(d.warmup_steps, max(1, steps // 10))
    params = TrainParams(steps=steps, batch_size=args.batch, lr=lr, seed=args.seed, warmup_steps=warmup)
    arch = init.arch if init is not None else RgbArch()
    ckpt = out.with_name(out.name + ".checkpoint")
    bar = tqdm(total=params.steps, desc=f"train ({device})", unit="step", dynamic_ncols=True)
    recent: list[float] = []
    t_train = time.monotonic()

    def info(step: int) -> dict:
        return {"steps_done": step, "seed": params.seed, "train_params": asdict(params), "device": device,
                "inputs": [Path(p).name for p in args.inputs], "every_n": args.every_n,
                "clip_every": args.clip_every, "modality": args.modality, "sim_frames": args.sim_frames,
                "init": None if init is None else {"weights": args.init, **{k: init.info.get(k) for k in (
                    "inputs", "steps_done", "init") if k in init.info}},
                "labels": {Path(p).name: {"candidates": st.candidates, "labelled": st.labelled,
                                          "negatives": st.negatives, "skipped": dict(st.skipped)}
                           for p, st in stats.items()},
                "n_samples": len(samples), "n_positive": n_pos, "n_dark": n_dark,
                "train_s": round(time.monotonic() - t_train, 1), "torch": str(torch.__version__)}

    def progress(step: int, losses: dict, model) -> None:
        recent.append(losses["loss"])
        del recent[:-50]
        bar.update(1)
        _gone(lock)
        if step % 10 == 0 or step == params.steps - 1:
            bar.set_postfix(loss=f"{np.mean(recent):.3f}")
        if args.checkpoint_every and (step + 1) % args.checkpoint_every == 0 and step + 1 < params.steps:
            _save(make_weights_payload(arch, model.state_dict(), info(step + 1)), ckpt)

    try:
        result = train_detector(samples, params=params, arch=arch, device=device, progress=progress,
                                init_state=None if init is None else init.state)
    finally:
        bar.close()
    meta = info(params.steps)
    meta["final_loss"] = float(np.mean(result.losses[-50:]))
    _save(make_weights_payload(arch, result.state_dict, meta), out)
    ckpt.unlink(missing_ok=True)
    total = time.monotonic() - t_start
    print(f"wrote {out} ({out.stat().st_size / 1e6:.1f} MB): {params.steps} steps x {params.batch_size} on {device} "
          f"in {total / 60:.1f} min ({meta['train_s'] / params.steps:.2f} s/step), "
          f"loss {result.losses[0]:.3f} -> {meta['final_loss']:.3f}")
    return 0


def _train_verifier(args: argparse.Namespace, out: Path, lock: PartialLock, *, steps: int, lr: float) -> int:
    """Mine patches from the training clips (:mod:`uav_replay.app.verify_data`), fit the verifier."""
    from dataclasses import asdict

    import numpy as np
    import torch
    from tqdm import tqdm

    from uav_replay.app.clips import Split, list_clips
    from uav_replay.app.verify_data import MineParams, mine_clip, mine_recording
    from uav_replay.pipeline.verify import PatchGeometry, make_verifier_payload
    from uav_replay.pipeline.verify_train import VerifierTrainParams, train_verifier

    t_start = time.monotonic()
    recordings = [Path(p) for p in args.inputs if Path(p).suffix == ".mcap"]
    clips = [c for p in args.inputs if Path(p).suffix != ".mcap" for c in list_clips(p, args.modality, split=Split.TRAIN)]
    if not clips and not recordings:
        raise UsageError(f"expected {args.modality} training clips in {', '.join(map(str, args.inputs))}, found none")
    detector = None
    if args.modality == "visible":
        from uav_replay.app.weights import load_detector

        detector = load_detector(None)
    mine, geometry = MineParams(rgb_every=args.clip_every), PatchGeometry()
    patches, labels, per_clip = [], [], {}
    for clip in tqdm(clips, desc="mine patches", unit="clip", dynamic_ncols=True):
        cp = mine_clip(clip, detector=detector, params=mine, geometry=geometry)
        patches.append(cp.patches)
        labels.append(cp.labels)
        per_clip[clip.name] = {"drone": int(cp.labels.sum()), "other": int(len(cp.labels) - cp.labels.sum())}
        _gone(lock)
    for rec in recordings:
        camera = "thermal" if args.modality == "thermal" else "rgb"
        print(f"mining {rec.name} through run's {camera} path ...", flush=True)
        cp = mine_recording(rec, camera=camera, params=mine, geometry=geometry)
        if not len(cp.labels):
            raise UsageError(f"expected {camera} frames with a truth box in {rec}, found none")
        patches.append(cp.patches)
        labels.append(cp.labels)
        per_clip[rec.name] = {"drone": int(cp.labels.sum()), "other": int(len(cp.labels) - cp.labels.sum())}
        _gone(lock)
    x, y = np.concatenate(patches), np.concatenate(labels)
    print(f"{len(clips)} training clips, {len(recordings)} recordings: {len(y)} patches, {int(y.sum())} drone, {int(len(y) - y.sum())} other")
    params = VerifierTrainParams(steps=steps, batch=args.batch, lr=lr, seed=args.seed)
    bar = tqdm(total=params.steps, desc="train verifier", unit="step", dynamic_ncols=True)
    t_train = time.monotonic()

    def progress(step: int, loss: float) -> None:
        bar.update(1)
        if step % 20 == 0:
            bar.set_postfix(loss=f"{loss:.3f}")
            _gone(lock)

    try:
        result = train_verifier(x, y, params=params, progress=progress)
    finally:
        bar.close()
    info = {"modality": args.modality, "inputs": [Path(p).name for p in args.inputs], "clips": per_clip,
            "mine_params": asdict(mine), "train_params": asdict(params), "n_patches": int(len(y)),
            "n_drone": int(y.sum()), "train_s": round(time.monotonic() - t_train, 1),
            "final_loss": float(np.mean(result.losses[-50:])), "torch": str(torch.__version__)}
    _save(make_verifier_payload(args.modality, params.width, geometry, result.state_dict, info), out)
    print(f"wrote {out} ({out.stat().st_size / 1e3:.0f} kB): {params.steps} steps x {params.batch} patches in "
          f"{(time.monotonic() - t_start) / 60:.1f} min, loss {result.losses[0]:.3f} -> {info['final_loss']:.3f}")
    return 0
