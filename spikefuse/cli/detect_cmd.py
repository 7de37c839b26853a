"""``spikefuse detect VIDEO``: run a frame detector over a video, write boxes and a video.

Loads a zoo detector from a local checkpoint (:func:`spikefuse.detect.load_detector`, read with
``weights_only=True``), runs it frame by frame in evaluation mode under ``torch.no_grad`` and
writes a CSV with one row per decoded frame — ``frame, t_us, present, x, y, w, h, score``: the
0-based frame index, its time ``round(frame·1e6/fps)`` µs, and the top-scoring drone box (label
1; ``x, y`` its top-left corner, ``w, h`` its size, px) when its score reaches
``--score-threshold``, else ``present = 0`` and empty box cells (the score column keeps the best
score seen, empty when the model returned no drone box at all). The box columns follow the
drone-videos label CSVs (``frame, present, x, y, w, h``). With ``--video`` (default
``<video name>.detect.mp4``; ``--no-video`` to skip) it also writes the frames with the box
drawn. Existing outputs are refused unless ``--overwrite``; outputs are written to a temporary
file and renamed when complete.

Without ``--checkpoint`` it uses the shipped default detector
(:data:`spikefuse.detect.infer.DEFAULT_CHECKPOINT`); when that file is missing the command says
how to train one — it never runs randomly initialised weights. With the shipped detector the
box and score are those of its second stage (``--verifier auto``, the default: the best of the
top five drone boxes by ``score^0.3 · verifier probability^0.7``,
:data:`spikefuse.detect.verify.DETECTOR_SCORE_WEIGHT`); ``--verifier none`` gives the
detector's top box alone, ``--verifier FILE`` another verifier.
"""

from __future__ import annotations

import argparse
import csv
import time
from pathlib import Path

from spikefuse.cli.inputs import finite_float
from spikefuse.cli.outputs import check_output, mp4_writer, staged_outputs

HELP = "run a frame detector over a video, write per-frame drone boxes (CSV) and a video"

CSV_COLUMNS = ("frame", "t_us", "present", "x", "y", "w", "h", "score")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("input", metavar="VIDEO", help="video file (.mp4/.avi/.mov/.mkv)")
    parser.add_argument("--checkpoint", default=None,
                        help="detector checkpoint (.pt from save_detector or a Lightning .ckpt "
                             "of DetectorModule); default: the shipped "
                             "spikefuse/detect/checkpoints/fcos_tiny_default.pt")
    parser.add_argument("--model", default=None,
                        help="zoo name of the detector (default: the one stored in the "
                             "checkpoint)")
    parser.add_argument("--out", default=None,
                        help="output CSV (default: <video name>.detect.csv in the current "
                             "folder)")
    parser.add_argument("--video", default=None,
                        help="annotated .mp4 (default: <video name>.detect.mp4 in the current "
                             "folder)")
    parser.add_argument("--no-video", action="store_true", help="do not write the video")
    parser.add_argument("--score-threshold", type=finite_float, default=0.5,
                        help="a drone box counts as present at or above this score (0.5)")
    parser.add_argument("--verifier", default="auto",
                        help="second stage: auto (the shipped verifier with the shipped "
                             "detector), none, or a verifier file")
    parser.add_argument("--max-frames", type=int, default=None, help="stop after this many")
    parser.add_argument("--start-frame", type=int, default=0, help="first frame (0)")
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    parser.add_argument("--overwrite", action="store_true", help="replace existing outputs")


def resolve_checkpoint(checkpoint: str | None) -> Path:
    """The checkpoint to load: ``checkpoint``, else the shipped default.

    Raises:
        ValueError: for a missing file, or when none is given and there is no default (saying
            how to train one).
    """
    from spikefuse.detect.infer import default_checkpoint

    if checkpoint is not None:
        path = Path(checkpoint)
        if not path.is_file():
            raise ValueError(f"no such checkpoint: {path}")
        return path
    return default_checkpoint()


def _annotate(rgb, frame_index: int, score: float, box, present: bool):
    """BGR frame with the box (green when present, grey when below threshold) and a caption."""
    import math

    import cv2

    bgr = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
    if box is not None:
        x, y, w, h = box
        colour = (0, 255, 0) if present else (128, 128, 128)
        cv2.rectangle(bgr, (int(round(x)), int(round(y))), (int(round(x + w)), int(round(y + h))),
                      colour, 2 if present else 1)
    caption = f"#{frame_index}"
    if not math.isnan(score):
        caption += f" drone {score:.2f}" + ("" if present else " (below threshold)")
    else:
        caption += " no drone"
    cv2.putText(bgr, caption, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(bgr, caption, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1,
                cv2.LINE_AA)
    return bgr


def run(args: argparse.Namespace) -> int:
    import math

    src = Path(args.input)
    ckpt = resolve_checkpoint(args.checkpoint)
    out_path = Path(args.out) if args.out else Path.cwd() / f"{src.stem}.detect.csv"
    check_output(out_path, args.overwrite, (".csv",))
    video_path = None
    if not args.no_video:
        video_path = Path(args.video) if args.video else Path.cwd() / f"{src.stem}.detect.mp4"
        check_output(video_path, args.overwrite, (".mp4",))
        if video_path.resolve() == out_path.resolve():
            raise ValueError("--out and --video must be different files")
    elif args.video is not None:
        raise ValueError("--video and --no-video exclude each other")
    if args.max_frames is not None and args.max_frames < 1:
        raise ValueError("--max-frames must be ≥ 1")
    if args.start_frame < 0:
        raise ValueError("--start-frame must be ≥ 0")
    from spikefuse.detect.infer import check_score_threshold

    check_score_threshold(args.score_threshold, "--score-threshold")
    if args.threads is not None and args.threads < 1:
        raise ValueError("--threads must be ≥ 1")

    import torch

    from spikefuse.detect import load_detector
    from spikefuse.detect.infer import best_drone_box, resolve_verifier
    from spikefuse.detect.verify import load_verifier, verify_output
    from spikefuse.events.labels import frame_times_us
    from spikefuse.events.video import iter_video_frames, probe_video

    info = probe_video(src)
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    model = load_detector(args.model, ckpt).eval()
    vpath = resolve_verifier(args.verifier, ckpt)
    verifier = None if vpath is None else load_verifier(vpath)

    from spikefuse.cli.progress import progress_bar

    total = max(int(info.frame_count) - args.start_frame, 0) or None
    if total is not None and args.max_frames is not None:
        total = min(total, args.max_frames)
    bar = progress_bar(total=total, desc="detect", unit="frame",
                       quiet=getattr(args, "quiet", False))
    n = n_present = 0
    busy = 0.0
    start = time.perf_counter()
    with staged_outputs(out_path, video_path, overwrite=args.overwrite) as (tmp_csv, tmp_video):
        writer = (None if tmp_video is None else
                  mp4_writer(tmp_video, info.fps, (info.width, info.height), video_path))
        try:
            with tmp_csv.open("w", newline="") as fh, torch.no_grad():
                table = csv.writer(fh)
                table.writerow(CSV_COLUMNS)
                for i, rgb in iter_video_frames(src, start_frame=args.start_frame,
                                                max_frames=args.max_frames):
                    image = torch.from_numpy(rgb).permute(2, 0, 1).float().div_(255.0)
                    t0 = time.perf_counter()
                    output = model([image])[0]
                    if verifier is not None:
                        output = verify_output(output, image, verifier)
                    busy += time.perf_counter() - t0
                    score, xyxy = best_drone_box(output)
                    box = None if xyxy is None else (xyxy[0], xyxy[1], xyxy[2] - xyxy[0],
                                                     xyxy[3] - xyxy[1])
                    present = box is not None and score >= args.score_threshold
                    t_us = int(frame_times_us([i], info.fps)[0])
                    cells = ([f"{v:.2f}" for v in box] if present else ["", "", "", ""])
                    table.writerow([i, t_us, int(present), *cells,
                                    "" if math.isnan(score) else f"{score:.4f}"])
                    n += 1
                    bar.update(1)
                    n_present += present
                    if writer is not None:
                        writer.write(_annotate(rgb, i, score, box, present))
        finally:
            bar.close()
            if writer is not None:
                writer.release()
        if n == 0:
            raise ValueError(f"{src}: no frame decodes at or after frame {args.start_frame}")
    wall = time.perf_counter() - start
    fps = n / busy if busy > 0 else float("nan")
    print(f"{src.name}: {n} frames, drone present (score ≥ {args.score_threshold}) in "
          f"{n_present / n:.1%}; model {type(model).__name__} from {ckpt}"
          + ("" if vpath is None else f", verified by {vpath.name}"))
    print(f"detector: {fps:.2f} frames/s (model only), {wall:.2f} s in all")
    print(f"wrote {out_path}" + (f" and {video_path}" if video_path is not None else ""))
    return 0
