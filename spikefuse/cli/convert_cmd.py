"""``spikefuse convert IN OUT.h5``: any supported input to the project's HDF5 format."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from spikefuse.cli.inputs import add_reader_arguments

HELP = "convert any supported input to the project's HDF5 recording format"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("input", help="recording: .h5, .aedat4, .npy/.npz, RPG folder or video")
    parser.add_argument("output", help="output .h5 file")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing output")
    parser.add_argument("--max-frames", type=int, default=None,
                        help="videos only: convert at most this many frames")
    parser.add_argument("--video-mode", choices=("dvs", "diff"), default=None,
                        help="videos only: DVS emulation or frame differencing")
    parser.add_argument("--frames", choices=("embed", "reference", "drop"), default="embed",
                        help="RGB frames: copy into the file, reference the source video (by "
                             "its path relative to the output and its absolute path), or leave "
                             "out (default: embed)")
    parser.add_argument("--compression", choices=("blosc-lz4", "gzip", "lzf", "none"),
                        default="blosc-lz4",
                        help="HDF5 compression (gzip: readable without hdf5plugin)")
    add_reader_arguments(parser)


def run(args: argparse.Namespace) -> int:
    from spikefuse.cli.inputs import reader_options, video_reader_options
    from spikefuse.cli.outputs import check_output
    from spikefuse.cli.progress import progress_bar
    from spikefuse.events.hdf5_writer import convert_to_hdf5

    out = check_output(Path(args.output), args.overwrite, (".h5", ".hdf5"))
    if args.max_frames is not None and args.max_frames < 1:
        raise ValueError("--max-frames must be ≥ 1")
    kwargs = video_reader_options(args.input, max_frames=("--max-frames", args.max_frames),
                                  mode=("--video-mode", args.video_mode))
    kwargs.update(reader_options(args.input, args))
    start = time.perf_counter()
    compression = None if args.compression == "none" else args.compression
    bar = progress_bar(desc="convert", unit="ev", unit_scale=True,
                       quiet=getattr(args, "quiet", False))

    def advance(done: int, total: int) -> None:
        if bar.total != total:
            bar.total = total
        bar.update(done - bar.n)

    try:
        convert_to_hdf5(args.input, out, overwrite=args.overwrite, frames=args.frames,
                        compression=compression, progress=advance, **kwargs)
    finally:
        bar.close()
    elapsed = time.perf_counter() - start
    print(f"wrote {out} ({out.stat().st_size / 1e6:.2f} MB) in {elapsed:.2f} s")
    return 0
