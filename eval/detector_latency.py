"""Detector zoo latency table (the analogue of the paper's Fig. 11B): a script, not a test.

Per model of :data:`spikefuse.detect.DETECTOR_NAMES` on one 640×512 RGB frame, eval mode,
``torch.no_grad``, random (untrained) weights:

- ``params``: parameter count (M).
- ``GFLOPs``: counted by ``torch.utils.flop_counter.FlopCounterMode`` over one forward pass
  (torch's convention: 2 FLOPs per multiply-accumulate; convolutions, matmuls and the other ops
  torch has formulas for; NMS, RoIAlign and elementwise ops are not counted).
- ``CPU ms``: median wall time of ``model([frame])`` over ``--repeats`` runs after
  ``--warmup`` runs, with ``torch.get_num_threads()`` threads (printed).
- Edge-FPGA estimate on a 16×16 systolic array with 256 kB SRAM (the paper's Zynq-7000
  setting) at ``--clock-mhz`` (100 MHz): every ``Conv2d``/``Linear`` executed in the forward pass
  (shapes recorded with forward hooks) is lowered to a GEMM ``M×K · K×N`` (``M`` output pixels
  or rows, ``N`` output channels / features per group, ``K = kh·kw·C_in/groups``; a grouped
  convolution is ``groups`` GEMMs).

  - ``analytic ms``: output-stationary folds,
    ``cycles = Σ ceil(M/16)·ceil(N/16)·(K + 3·16 − 2)`` (each fold streams ``K`` operands plus
    the array's fill and drain), no memory stalls. Labelled *analytic*; it is not SCALE-Sim.
  - ``SCALE-Sim ms``: the ``scalesim`` package (SCALE-Sim v3; ``pip install -e
    ".[scalesim]"``) run in GEMM mode on the same layers, output-stationary dataflow, 16×16
    array, SRAM 128 kB ifmap + 64 kB filter + 64 kB ofmap = 256 kB, user interface bandwidth
    ``--scalesim-bandwidth`` words/cycle; its total cycles (compute + stalls,
    ``COMPUTE_REPORT.csv``) summed over layers, each distinct GEMM simulated once, whole.
    SCALE-Sim builds cycle-level operand traces, so only ``--scalesim-models`` are simulated
    (default ``fcos_tiny``); ``-`` elsewhere. Two patches, applied at run time, make it faster
    without changing a figure (every report identical, tested): no disabled ``tqdm`` bar per
    request row, and operand matrices and buffer traces grown in chunks instead of re-copied at
    every fold and prefetch (quadratic in the layer's size). Measured here: 1.6–1.9× on small
    layers; ``32768 × 16 × 144`` (3.8 M cycles) in 64 s, 59 thousand simulated cycles per
    second (speed printed per layer). Memory is the limit: SCALE-Sim holds its traces in
    memory, 2.6 GB at its peak for that layer, more than 20 GB for ``81920 × 16 × 144``.
    ``--scalesim-cache FILE`` keeps every simulated layer's cycles in a JSON file (written after
    each layer), so an interrupted run resumes and later runs reuse it. Simulating a slice of a
    layer and scaling it by its folds is *not* offered: against whole-layer runs it was off by
    −72 … +49 % (SCALE-Sim's stalls depend on whether the whole layer's operands fit the SRAM).

Backbone-only ops (pooling, activations, NMS, RoIAlign, post-processing) are not in either
estimate. Usage::

    python eval/detector_latency.py [--models fcos_tiny ssdlite320_mobilenet_v3_large]
        [--repeats 5] [--threads 2] [--scalesim-models fcos_tiny]
        [--scalesim-cache runs/scalesim_cycles.json]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from torch import nn

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from spikefuse.detect import DETECTOR_NAMES, build_detector, count_parameters  # noqa: E402

FRAME_W, FRAME_H = 640, 512
ARRAY = 16
SRAM_KB = {"ifmap": 128, "filter": 64, "ofmap": 64}  # 256 kB in all


def gemm_layers(model: nn.Module, image: torch.Tensor) -> list[tuple[int, int, int, int]]:
    """The ``(M, N, K, repeats)`` GEMMs of every Conv2d/Linear call in one forward pass."""
    gemms: list[tuple[int, int, int, int]] = []

    def conv_hook(mod: nn.Conv2d, inp, out):
        n_img, c_out, h, w = out.shape
        kh, kw = mod.kernel_size
        g = mod.groups
        gemms.append((n_img * h * w, c_out // g, kh * kw * (mod.in_channels // g), g))

    def linear_hook(mod: nn.Linear, inp, out):
        rows = inp[0].numel() // mod.in_features
        gemms.append((rows, mod.out_features, mod.in_features, 1))

    handles = []
    for m in model.modules():
        if isinstance(m, nn.Conv2d):
            handles.append(m.register_forward_hook(conv_hook))
        elif isinstance(m, nn.Linear):
            handles.append(m.register_forward_hook(linear_hook))
    try:
        with torch.no_grad():
            model([image])
    finally:
        for h in handles:
            h.remove()
    return gemms


def analytic_cycles(gemms, array: int = ARRAY) -> int:
    """Output-stationary fold count times (K + fill + drain), summed; no memory stalls."""
    return sum(math.ceil(m / array) * math.ceil(n / array) * (k + 3 * array - 2) * g
               for m, n, k, g in gemms)


def count_flops(model: nn.Module, image: torch.Tensor) -> int:
    from torch.utils.flop_counter import FlopCounterMode

    counter = FlopCounterMode(display=False)
    with torch.no_grad(), counter:
        model([image])
    return counter.get_total_flops()


def cpu_latency_ms(model: nn.Module, image: torch.Tensor, repeats: int, warmup: int) -> float:
    times = []
    with torch.no_grad():
        for _ in range(warmup):
            model([image])
        for _ in range(repeats):
            t0 = time.perf_counter()
            model([image])
            times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times)


_SCALESIM_CFG = """[general]
run_name = spikefuse

[architecture_presets]
ArrayHeight : {array}
ArrayWidth : {array}
IfmapSramSzkB : {ifmap}
FilterSramSzkB : {filter}
OfmapSramSzkB : {ofmap}
IfmapOffset : 0
FilterOffset : 10000000
OfmapOffset : 20000000
Bandwidth : {bw}
Dataflow : os
ReadRequestBuffer : 32
WriteRequestBuffer : 32

[layout]
IfmapCustomLayout : False
IfmapSRAMBankBandwidth : 10
IfmapSRAMBankNum : 10
IfmapSRAMBankPort : 2
FilterCustomLayout : False
FilterSRAMBankBandwidth : 10
FilterSRAMBankNum : 10
FilterSRAMBankPort : 2

[sparsity]
SparsitySupport : false
SparseRep : ellpack_block
OptimizedMapping : false
BlockSize : 8
RandomNumberGeneratorSeed : 40

[run_presets]
InterfaceBandwidth : USER
UseRamulatorTrace : False
"""


def _scalar_max(*args):
    """``max`` over numbers or arrays of numbers that always returns a Python scalar, so
    SCALE-Sim's ``int(max(a))`` on ``(N, 1)`` arrays keeps working under numpy ≥ 2.3 (both
    modules only take ``max`` of cycle counts and lengths)."""
    if len(args) == 1:
        return np.asarray(args[0]).max().item()
    return max(np.asarray(a).max().item() for a in args)


def patch_scalesim_for_numpy2() -> None:
    """SCALE-Sim 3.0 calls ``int(max(a))`` on ``(N, 1)`` cycle arrays (the builtin ``max`` over
    rows gives a one-element array), which numpy ≥ 2.3 refuses to turn into an ``int``. Shadow
    ``max`` in the two modules that do it with :func:`_scalar_max` (same values, scalars)."""
    from scalesim.memory import double_buffered_scratchpad_mem, read_buffer

    for mod in (read_buffer, double_buffered_scratchpad_mem):
        mod.max = _scalar_max


def _no_progress_bar(iterable, **_):
    return iterable


def patch_scalesim_progress_bars() -> None:
    """SCALE-Sim 3.0's read and write buffers wrap their per-cycle loops in
    ``tqdm(..., disable=True)``: a disabled bar built for every request row, a quarter of the
    simulation's time here. Replace it in those two modules by the bare iterable (the same
    loop; the bars were never shown)."""
    from scalesim.memory import read_buffer, write_buffer

    for mod in (read_buffer, write_buffer):
        mod.tqdm = _no_progress_bar


class _ChunkedRows(np.lib.mixins.NDArrayOperatorsMixin):
    """A 2-D array grown by ``np.concatenate((this, rows), axis=0)`` kept as a list of row
    chunks (copies of the appended rows), joined once on any other use.

    SCALE-Sim 3.0 builds its operand matrices fold by fold and its buffer traces prefetch by
    prefetch that way, copying everything so far at every step: quadratic in the layer's size,
    most of the time of a large layer here. Through NumPy's ``__array_function__`` protocol
    those appends become list appends; everything else (indexing, item assignment, ufuncs and
    operators, ``np.amin``, ``np.column_stack``, ``np.savetxt`` …) works on the joined array —
    the same values the copies would have held.
    """

    def __init__(self, first) -> None:
        first = np.asarray(first)
        if first.ndim != 2:
            raise ValueError(f"_ChunkedRows holds 2-D arrays; got shape {first.shape}")
        self._chunks = [first]

    def joined(self) -> np.ndarray:
        if len(self._chunks) > 1:
            self._chunks = [np.concatenate(self._chunks, axis=0)]
        return self._chunks[0]

    @property
    def shape(self) -> tuple[int, int]:
        return (sum(c.shape[0] for c in self._chunks), self._chunks[0].shape[1])

    def __array_function__(self, func, types, args, kwargs):
        if (func is np.concatenate and len(args) == 1 and isinstance(args[0], tuple | list)
                and args[0] and args[0][0] is self and set(kwargs) <= {"axis"}
                and kwargs.get("axis", 0) == 0
                and not any(isinstance(a, _ChunkedRows) for a in args[0][1:])):
            rows = [np.array(a, copy=True) for a in args[0][1:]]
            if all(r.ndim == 2 and r.shape[1] == self._chunks[0].shape[1] for r in rows):
                self._chunks.extend(rows)
                return self
        return func(*self._plain(args), **self._plain(kwargs))

    def __array_ufunc__(self, ufunc, method, *inputs, **kwargs):
        return getattr(ufunc, method)(*self._plain(inputs), **self._plain(kwargs))

    @classmethod
    def _plain(cls, value):
        if isinstance(value, _ChunkedRows):
            return value.joined()
        if isinstance(value, tuple | list):
            return type(value)(cls._plain(v) for v in value)
        if isinstance(value, dict):
            return {k: cls._plain(v) for k, v in value.items()}
        return value

    def __array__(self, dtype=None, copy=None):
        a = self.joined()
        if dtype is not None and np.dtype(dtype) != a.dtype:
            return a.astype(dtype)
        return a.copy() if copy else a

    def __getitem__(self, key):
        return self.joined()[key]

    def __setitem__(self, key, value) -> None:
        self.joined()[key] = value

    def __len__(self) -> int:
        return self.shape[0]

    def __iter__(self):
        return iter(self.joined())

    def __getattr__(self, name):
        if name.startswith("__"):
            raise AttributeError(name)
        return getattr(self.joined(), name)


def _chunked_attribute(name: str) -> property:
    """A property that keeps every 2-D array assigned to ``name`` as :class:`_ChunkedRows`."""
    slot = f"_spikefuse_chunked_{name}"

    def get(self):
        return self.__dict__[slot]

    def set_(self, value):
        if isinstance(value, np.ndarray) and value.ndim == 2:
            value = _ChunkedRows(value)
        self.__dict__[slot] = value

    prop = property(get, set_)
    prop.fget._spikefuse_chunked = True
    return prop


# SCALE-Sim 3.0's classes and their attributes grown row by row with ``np.concatenate``.
_GROWN_ATTRIBUTES = {
    ("scalesim.compute.systolic_compute_os", "systolic_compute_os"): (
        "ifmap_prefetch_matrix", "filter_prefetch_matrix", "ifmap_demand_matrix",
        "filter_demand_matrix", "ofmap_demand_matrix"),
    ("scalesim.memory.read_buffer", "read_buffer"): ("trace_matrix",),
    ("scalesim.memory.write_buffer", "write_buffer"): ("trace_matrix", "cycles_vec"),
    ("scalesim.memory.double_buffered_scratchpad_mem", "double_buffered_scratchpad"): (
        "ifmap_trace_matrix", "filter_trace_matrix", "ofmap_trace_matrix"),
}


def patch_scalesim_traces() -> None:
    """Make SCALE-Sim 3.0's row-by-row growth of its operand matrices and traces linear: the
    attributes of :data:`_GROWN_ATTRIBUTES` become :func:`_chunked_attribute` properties."""
    import importlib

    for (module, cls_name), names in _GROWN_ATTRIBUTES.items():
        cls = getattr(importlib.import_module(module), cls_name)
        for name in names:
            current = cls.__dict__.get(name)
            if not (isinstance(current, property)
                    and getattr(current.fget, "_spikefuse_chunked", False)):
                setattr(cls, name, _chunked_attribute(name))


def scalesim_reports(shapes, bandwidth: int) -> dict[str, str]:
    """Runs SCALE-Sim once on the ``(M, N, K)`` GEMMs (sorted, distinct) with this module's
    patches and returns its CSV reports, ``{file name: text}``."""
    import contextlib
    import io

    from scalesim.scale_sim import scalesim

    patch_scalesim_for_numpy2()
    patch_scalesim_progress_bars()
    patch_scalesim_traces()
    shapes = sorted(set(shapes))
    work = Path(tempfile.mkdtemp(prefix="scalesim-"))
    try:
        cfg = work / "zynq.cfg"
        cfg.write_text(_SCALESIM_CFG.format(array=ARRAY, bw=bandwidth, **SRAM_KB))
        topo = work / "layers.csv"
        lines = ["Layer, M, N, K,"]
        lines += [f"L{i}, {m}, {n}, {k}," for i, (m, n, k) in enumerate(shapes)]
        topo.write_text("\n".join(lines) + "\n")
        layout = work / "layout.csv"  # required file; unused with custom layouts off
        layout.write_text("Layer name,\n")
        sim = scalesim(save_disk_space=True, verbose=False, config=str(cfg),
                       topology=str(topo), layout=str(layout), input_type_gemm=True)
        with contextlib.redirect_stdout(io.StringIO()):
            sim.run_scale(top_path=str(work))
        return {p.name: p.read_text() for p in sorted(work.rglob("*_REPORT.csv"))}
    finally:
        shutil.rmtree(work, ignore_errors=True)


def run_scalesim(shapes, bandwidth: int) -> dict[tuple[int, int, int], int]:
    """SCALE-Sim's total cycles of each ``(M, N, K)`` GEMM (one topology run)."""
    shapes = sorted(set(shapes))
    report = scalesim_reports(shapes, bandwidth).get("COMPUTE_REPORT.csv")
    if report is None:
        raise RuntimeError("SCALE-Sim wrote no COMPUTE_REPORT.csv")
    rows = [r.split(",") for r in report.strip().splitlines()[1:]]
    if len(rows) != len(shapes):
        raise RuntimeError(f"SCALE-Sim reported {len(rows)} layers for {len(shapes)}")
    return {shape: int(float(row[1])) for shape, row in zip(shapes, rows, strict=True)}


def scalesim_cycles(gemms, bandwidth: int, cache: dict, simulate=None, on_layer=None) -> int:
    """Total SCALE-Sim cycles of the ``(M, N, K, repeats)`` GEMMs.

    Args:
        gemms: from :func:`gemm_layers`.
        bandwidth: interface bandwidth, words/cycle.
        cache: ``(M, N, K)`` → cycles, filled in place; shapes in it are not simulated again.
        simulate: ``shapes, bandwidth → {shape: cycles}`` (default :func:`run_scalesim`).
        on_layer: called as ``on_layer(shape, cycles, seconds)`` after each simulated shape
            (smallest first, so an interrupted run keeps the most layers).
    """
    simulate = run_scalesim if simulate is None else simulate
    todo = sorted({(m, n, k) for m, n, k, _ in gemms} - set(cache),
                  key=lambda s: analytic_cycles([(*s, 1)]))
    for shape in todo:
        t0 = time.perf_counter()
        cache[shape] = int(simulate([shape], bandwidth)[shape])
        if on_layer is not None:
            on_layer(shape, cache[shape], time.perf_counter() - t0)
    return sum(cache[(m, n, k)] * g for m, n, k, g in gemms)


def load_cycle_cache(path: Path | None, bandwidth: int) -> dict:
    """The cycles cached in ``path`` for this array, SRAM and bandwidth (empty if none)."""
    if path is None or not path.is_file():
        return {}
    data = json.loads(path.read_text())
    if data.get("setting") != _cache_setting(bandwidth):
        raise ValueError(f"{path} holds SCALE-Sim cycles of another setting "
                         f"({data.get('setting')}); give another --scalesim-cache")
    return {tuple(int(v) for v in key.split(",")): int(c) for key, c in data["cycles"].items()}


def save_cycle_cache(path: Path, bandwidth: int, cache: dict) -> None:
    """Writes ``cache`` to ``path`` (via a temporary file, so a kill never truncates it)."""
    data = {"setting": _cache_setting(bandwidth),
            "cycles": {",".join(map(str, k)): v for k, v in sorted(cache.items())}}
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=1))
    tmp.replace(path)


def _cache_setting(bandwidth: int) -> dict:
    return {"array": ARRAY, "sram_kb": SRAM_KB, "bandwidth": bandwidth, "dataflow": "os",
            "scalesim": "3"}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--models", nargs="+", default=list(DETECTOR_NAMES), choices=DETECTOR_NAMES)
    p.add_argument("--repeats", type=int, default=5, help="timed runs per model (≥ 5)")
    p.add_argument("--warmup", type=int, default=2, help="untimed runs first")
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    p.add_argument("--clock-mhz", type=float, default=100.0, help="systolic array clock")
    p.add_argument("--scalesim-models", nargs="*", default=["fcos_tiny"],
                   help="models to simulate with SCALE-Sim (slow on big models); none: skip")
    p.add_argument("--scalesim-bandwidth", type=int, default=10,
                   help="SCALE-Sim interface bandwidth, words/cycle (10)")
    p.add_argument("--scalesim-cache", type=Path, default=None,
                   help="JSON file of simulated layers' cycles, read and written per layer")
    args = p.parse_args(argv)
    if not (math.isfinite(args.clock_mhz) and args.clock_mhz > 0):
        p.error(f"--clock-mhz must be a finite number > 0; got {args.clock_mhz}")
    if args.repeats < 5:
        p.error("--repeats must be ≥ 5")
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    try:
        import scalesim  # noqa: F401

        have_scalesim = True
    except ImportError:
        have_scalesim = False

    torch.manual_seed(0)
    image = torch.rand(3, FRAME_H, FRAME_W)
    load = os.getloadavg()
    print(f"frame {FRAME_W}×{FRAME_H}, torch {torch.__version__}, "
          f"{torch.get_num_threads()} threads, load average {load[0]:.2f} {load[1]:.2f} "
          f"{load[2]:.2f}, {args.repeats} repeats after {args.warmup} warm-up")
    sim_note = "v3 (scalesim package), os dataflow" if have_scalesim else "not installed"
    print(f"FLOPs: torch.utils.flop_counter.FlopCounterMode (2 per MAC); FPGA: {ARRAY}×{ARRAY} "
          f"array, 256 kB SRAM, {args.clock_mhz:g} MHz; analytic = output-stationary folds, "
          f"no stalls; SCALE-Sim {sim_note}")
    header = (f"{'model':40s} {'params M':>9s} {'GFLOPs':>8s} {'CPU ms':>9s} {'GEMMs':>6s} "
              f"{'analytic ms':>12s} {'SCALE-Sim ms':>13s} {'sim s':>6s}")
    print(header)
    print("-" * len(header))
    try:
        cache = load_cycle_cache(args.scalesim_cache, args.scalesim_bandwidth)
    except (ValueError, KeyError, json.JSONDecodeError) as exc:
        p.error(f"--scalesim-cache: {exc}")

    def on_layer(shape, cycles, seconds):
        print(f"# SCALE-Sim {shape}: {cycles} cycles in {seconds:.0f} s "
              f"({cycles / max(seconds, 1e-9):.0f} cycles/s)", file=sys.stderr, flush=True)
        if args.scalesim_cache is not None:
            save_cycle_cache(args.scalesim_cache, args.scalesim_bandwidth, cache)

    for name in args.models:
        model = build_detector(name).eval()
        params = count_parameters(model)
        flops = count_flops(model, image)
        cpu = cpu_latency_ms(model, image, args.repeats, args.warmup)
        gemms = gemm_layers(model, image)
        analytic = analytic_cycles(gemms) / (args.clock_mhz * 1e3)
        sim_ms = sim_s = "-"
        if have_scalesim and name in (args.scalesim_models or []):
            t0 = time.perf_counter()
            try:
                cycles = scalesim_cycles(gemms, args.scalesim_bandwidth, cache,
                                         on_layer=on_layer)
                sim_ms = f"{cycles / (args.clock_mhz * 1e3):.1f}"
            except Exception as exc:  # e.g. scalesim 3.0.0 fails under numpy 2
                print(f"# SCALE-Sim failed on {name}: {type(exc).__name__}: {exc}",
                      file=sys.stderr)
                sim_ms = "failed"
            sim_s = f"{time.perf_counter() - t0:.0f}"
        print(f"{name:40s} {params / 1e6:9.2f} {flops / 1e9:8.2f} {cpu:9.1f} "
              f"{sum(g for *_, g in gemms):6d} {analytic:12.1f} {sim_ms:>13s} {sim_s:>6s}",
              flush=True)
        del model
    return 0


if __name__ == "__main__":
    from spikefuse.cli import script_main

    sys.exit(script_main(main, "detector_latency.py"))
