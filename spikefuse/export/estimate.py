"""Cycle and memory *estimates* of the HLS kernel, from its loop bounds and initiation intervals.

These are estimates until the kernel is synthesized (``vitis_hls -f hls/run_hls.tcl``; the
``csynth`` report gives the real latency): the initiation intervals are the ones the source's
``#pragma HLS PIPELINE II=…`` requests (read from ``hls/src/spikefuse_filter.cpp``, so the
estimate follows the code), the trip counts follow from the sensor and
:class:`~spikefuse.export.hls.HlsGeometry`, and the pipeline depths, fixed overhead and fusion
latency are *assumptions* (:class:`Assumptions`), stated beside every figure.

Model, per epoch with ``m`` events::

    layer 1     (m − 1)·II_events + depth_events            (0 when m = 0)
    scan        (H·words − 1)·II_scan + depth_scan          (layers 2–4, lanes px per cycle)
    columns     (W − 1)·II_cols + depth_cols                (column histogram and maximum)
    fusion      fusion_cycles
    overhead    overhead_cycles                             (start/finish handshakes)

The paper's figures (Section 3.4, Vitis HLS on xc7z035 at 12 ns): layer 1 takes 65 cycles per
event (1.28 M events/s); layers 2, 3 and the fusion take 3.78 ms = 315,000 cycles per epoch.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path

from spikefuse.export.hls import HLS_DIR, HlsGeometry

PAPER_CLOCK_NS = 12.0
"""The paper's clock period (ns)."""

PAPER_CYCLES_PER_EVENT = 65
"""The paper's layer-1 cycles per event."""

PAPER_EPOCH_MS = 3.78
"""The paper's layers 2–3 + fusion time per epoch (ms)."""

PAPER_EPOCH_CYCLES = round(PAPER_EPOCH_MS * 1e6 / PAPER_CLOCK_NS)
"""315,000 cycles."""

KERNEL_SOURCE = HLS_DIR / "src" / "spikefuse_filter.cpp"

BRAM18_SHAPES = ((16384, 1), (8192, 2), (4096, 4), (2048, 9), (1024, 18), (512, 36))
"""7-series BRAM18 aspect ratios (depth, width)."""

_LOOP = re.compile(r"^\s*([A-Z_][A-Z0-9_]*):\s*$")
_II = re.compile(r"#pragma\s+HLS\s+PIPELINE\s+II\s*=\s*(\d+)")


@dataclass(frozen=True)
class Assumptions:
    """What the estimate assumes (not read from the code; synthesis will tell).

    Attributes:
        depth_events: pipeline depth of the event loop (AXI read, bitmap and potential
            read-modify-write, saturation), cycles.
        depth_scan: pipeline depth of the scan (two memory reads, depth-table lookup,
            compare, histogram update), cycles.
        depth_cols: pipeline depth of the column loop, cycles.
        fusion_cycles: one fusion step (a few unpipelined double operations), cycles.
        overhead_cycles: start, argument and finish handshakes per call, cycles.
    """

    depth_events: int = 12
    depth_scan: int = 8
    depth_cols: int = 4
    fusion_cycles: int = 200
    overhead_cycles: int = 32


def pipeline_iis(source: str | Path = KERNEL_SOURCE) -> dict[str, int]:
    """The ``II`` each labelled, pipelined loop of the kernel requests.

    A loop counts when a line holds only its label (``SF_SCAN:``) and a ``#pragma HLS PIPELINE
    II=n`` follows before the next label.

    Args:
        source: the kernel's C++ file.

    Returns:
        ``{label: II}``.

    Raises:
        ValueError: when a required loop (``SF_EVENTS``, ``SF_SCAN``, ``SF_COLS``) has no II.
    """
    text = Path(source).read_text()
    out: dict[str, int] = {}
    label = None
    for line in text.splitlines():
        m = _LOOP.match(line)
        if m:
            label = m.group(1)
            continue
        m = _II.search(line)
        if m and label is not None and label not in out:
            out[label] = int(m.group(1))
    missing = [k for k in ("SF_EVENTS", "SF_SCAN", "SF_COLS") if k not in out]
    if missing:
        raise ValueError(f"{source}: no PIPELINE II found for loop(s) {missing}")
    return out


@dataclass(frozen=True)
class CycleEstimate:
    """Estimated cycles of one kernel configuration.

    Attributes:
        geometry: the kernel geometry.
        iis: the pipelined loops' II (from the source).
        assumptions: the assumed depths and overheads.
        scan_cycles, cols_cycles: layers 2–4 (scan) and the column readout.
        fusion_cycles, overhead_cycles: as assumed.
    """

    geometry: HlsGeometry
    iis: dict[str, int]
    assumptions: Assumptions
    scan_cycles: int
    cols_cycles: int
    fusion_cycles: int
    overhead_cycles: int

    @property
    def cycles_per_event(self) -> int:
        """Steady-state layer-1 cycles per event (the event loop's II)."""
        return self.iis["SF_EVENTS"]

    def layer1_cycles(self, n_events: int) -> int:
        """Layer-1 cycles for ``n_events`` events in one epoch."""
        if n_events <= 0:
            return 0
        return (n_events - 1) * self.iis["SF_EVENTS"] + self.assumptions.depth_events

    @property
    def epoch_cycles(self) -> int:
        """Layers 2–4 + fusion + overhead per epoch — the quantity the paper's 3.78 ms
        measures (layer 1 excluded)."""
        return self.scan_cycles + self.cols_cycles + self.fusion_cycles + self.overhead_cycles

    def total_cycles(self, n_events: int) -> int:
        """Everything in one epoch with ``n_events`` events."""
        return self.layer1_cycles(n_events) + self.epoch_cycles


def estimate_cycles(geom: HlsGeometry, iis: dict[str, int] | None = None,
                    assumptions: Assumptions | None = None) -> CycleEstimate:
    """Estimates a geometry's cycles (see the module docstring's model).

    Args:
        geom: from :func:`spikefuse.export.hls.geometry`.
        iis: loop IIs; default :func:`pipeline_iis` of the shipped kernel.
        assumptions: default :class:`Assumptions`.

    Returns:
        :class:`CycleEstimate`.
    """
    iis = pipeline_iis() if iis is None else dict(iis)
    a = Assumptions() if assumptions is None else assumptions
    scan = (geom.height * geom.words - 1) * iis["SF_SCAN"] + a.depth_scan
    cols = (geom.width - 1) * iis["SF_COLS"] + a.depth_cols
    return CycleEstimate(geom, iis, a, scan, cols, a.fusion_cycles, a.overhead_cycles)


def bram18(depth: int, width_bits: int) -> int:
    """BRAM18 blocks of one ``depth × width`` memory: the best 7-series aspect ratio.

    An approximation (the tool may map small memories to LUTRAM, or pack differently).
    """
    return min(math.ceil(depth / d) * math.ceil(width_bits / w) for d, w in BRAM18_SHAPES)


def memory_estimate(geom: HlsGeometry) -> dict[str, dict[str, int]]:
    """Bits and approximate BRAM18 blocks of the kernel's state arrays.

    Returns:
        ``{name: {"banks", "depth", "width", "bits", "bram18"}}`` plus ``"total"``.
    """
    out = {}
    tb = tt = 0
    for name, (banks, depth, width) in geom.memories().items():
        bits = banks * depth * width
        blocks = banks * bram18(depth, width)
        out[name] = {"banks": banks, "depth": depth, "width": width, "bits": bits,
                     "bram18": blocks}
        tb += bits
        tt += blocks
    out["total"] = {"bits": tb, "bram18": tt}
    return out
