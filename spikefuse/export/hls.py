"""HLS export: the kernel's weight header, golden vectors, and C-simulation with g++.

:func:`to_hls` writes into one folder (a "generation", what ``hls/Makefile``'s ``GEN`` points at):

- ``sf_params.h`` — every constant the kernel is compiled with: sensor and bin sizes, the
  fixed-point format, the raw integer span kernels, velocity and depth tables and threshold (shape,
  min and max in comments), the kernel geometry (lanes, banks, bank depths, potential width)
  and an include guard;
- ``golden_<source>.txt`` — filter vectors per epoch source (``random``, ``synthetic``, ``sim``:
  :mod:`spikefuse.export.golden`) and ``golden_fusion.txt``;
- ``manifest.json`` — the config, quantization errors, geometry and vector summaries.

Kernel geometry (:class:`HlsGeometry`, see ``hls/README.md``): the epoch scan evaluates
``lanes`` neighbouring pixels of one row per cycle. The 2H potentials are stored in words of
``lanes`` pixels, the words of a row spread cyclically over ``eh_banks`` memories (an event's
``s`` columns touch at most ``eh_touch`` consecutive words, one per bank); the 2V potentials in
the same words, rows spread cyclically over ``ev_banks ≥ s`` memories (an event's ``s`` rows,
one per bank). So layer 1 updates all ``2s`` potentials of an event in one pipelined iteration
and the scan reads one word of each array per cycle.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from spikefuse.export import golden
from spikefuse.export.fixed_point import QuantizedFilter, choose_frac_bits, quantize_filter
from spikefuse.snn.config import FilterConfig, polarity_code

DEFAULT_LANES = 8
"""Pixels the epoch scan evaluates per cycle."""

LANE_CHOICES = (1, 2, 4, 8, 16, 32)
"""Allowed ``lanes`` (a power of two; the binarize bitmap word holds one bit per lane)."""

DEFAULT_MAX_EVENTS = 1 << 20
"""Default bound of the kernel's event buffer per epoch (``SF_MAX_EVENTS``)."""

HLS_DIR = Path(__file__).resolve().parents[2] / "hls"
"""The repository's ``hls/`` folder (kernel sources, Makefile)."""

VECTOR_SOURCES = ("random", "synthetic", "sim")
"""Epoch sources :func:`to_hls` can write golden vectors for."""


def _pow2_at_least(n: int) -> int:
    p = 1
    while p < n:
        p *= 2
    return p


@dataclass(frozen=True)
class HlsGeometry:
    """Sizes of the kernel's arrays (all derived; see the module docstring).

    Attributes:
        width, height: sensor (px).
        span: ``s``.
        lanes: pixels per scan cycle (and per potential word).
        words: words per row, ``ceil(W / lanes)``.
        eh_touch: most words an event's ``s`` 2H potentials span.
        eh_banks: 2H memories (power of two ≥ ``eh_touch``).
        eh_bank_words: words of one row in one 2H bank, ``ceil(words / eh_banks)``.
        ev_banks: 2V memories (power of two ≥ ``s``).
        ev_bank_rows: rows per 2V bank, ``ceil(H / ev_banks)``.
        pot_max: saturation value of a potential (raw units).
        pot_bits: bits of a potential, ``ceil(log2(pot_max + 1))``.
        max_events: bound of the event buffer.
    """

    width: int
    height: int
    span: int
    lanes: int
    words: int
    eh_touch: int
    eh_banks: int
    eh_bank_words: int
    ev_banks: int
    ev_bank_rows: int
    pot_max: int
    pot_bits: int
    max_events: int

    @property
    def pot_ctype(self) -> str:
        """The C type of a potential."""
        return "uint8_t" if self.pot_bits <= 8 else "uint16_t" if self.pot_bits <= 16 \
            else "uint32_t"

    @property
    def padded_width(self) -> int:
        """``words · lanes`` (the scan's row length, px)."""
        return self.words * self.lanes

    def memories(self) -> dict[str, tuple[int, int, int]]:
        """The kernel's on-chip state: ``{name: (banks, depth in words, word width in bits)}``
        at the exact bit widths (``pot_bits`` per lane; 16-bit column counters)."""
        h = self.height
        return {
            "eh (2H potentials)": (self.eh_banks, h * self.eh_bank_words,
                                   self.lanes * self.pot_bits),
            "ev (2V potentials)": (self.ev_banks, self.ev_bank_rows * self.words,
                                   self.lanes * self.pot_bits),
            "bmap (layer-1 bits)": (1, h * self.words, self.lanes),
            "colpix (column counts)": (self.lanes, self.words, 16),
        }


def geometry(qf: QuantizedFilter, lanes: int = DEFAULT_LANES,
             max_events: int = DEFAULT_MAX_EVENTS) -> HlsGeometry:
    """The kernel geometry of a quantized filter.

    Args:
        qf: the quantized filter.
        lanes: pixels per scan cycle, one of :data:`LANE_CHOICES`.
        max_events: event buffer bound (≥ 1).

    Returns:
        The :class:`HlsGeometry`.

    Raises:
        ValueError: for bad ``lanes`` / ``max_events`` or a sensor of 65536 px or more per side.
    """
    if lanes not in LANE_CHOICES:
        raise ValueError(f"lanes must be one of {LANE_CHOICES}; got {lanes!r}")
    if isinstance(max_events, bool) or int(max_events) != max_events or max_events < 1:
        raise ValueError(f"max_events must be an integer ≥ 1; got {max_events!r}")
    cfg = qf.cfg
    if cfg.width >= 65536 or cfg.height >= 65536:
        raise ValueError("the kernel takes sensors below 65536 px per side (16-bit events)")
    s = cfg.span
    words = -(-cfg.width // lanes)
    eh_touch = (lanes - 1 + s - 1) // lanes + 1
    eh_banks = _pow2_at_least(eh_touch)
    ev_banks = _pow2_at_least(s)
    pot = qf.potential_max()
    return HlsGeometry(cfg.width, cfg.height, s, lanes, words, eh_touch, eh_banks,
                       -(-words // eh_banks), ev_banks, -(-cfg.height // ev_banks), pot,
                       max(1, int(pot).bit_length()), int(max_events))


def _c_array(ctype: str, name: str, size_macro: str, values, doc: str) -> str:
    arr = np.asarray(values, dtype=np.int64)
    body = ", ".join(str(int(v)) for v in arr)
    return (f"/* {doc}\n * shape ({arr.size},), min {int(arr.min())}, max {int(arr.max())} */\n"
            f"static const {ctype} {name}[{size_macro}] = {{{body}}};\n")


def params_header(qf: QuantizedFilter, geom: HlsGeometry) -> str:
    """The text of ``sf_params.h``.

    Args:
        qf: the quantized filter.
        geom: its kernel geometry.

    Returns:
        C header text (C99/C++ compatible, ``stdint.h`` types).
    """
    c = qf.cfg
    f = qf.frac_bits
    g = geom

    def deq(v):
        return f"{v / qf.scale:.10g}"

    lines = [
        "/* sf_params.h — the ego-motion filter's constants for the spikefuse HLS kernel.",
        " * Generated by spikefuse.export.to_hls; do not edit (regenerate with export/to_hls.py).",
        " *",
        " * Fixed-point format: every span weight, table entry and the threshold is a raw",
        f" * integer q meaning q / 2^{f} events (SF_FRAC_BITS = {f}). Weights and tables are",
        " * rounded to nearest, the threshold floored (decision-exact, see",
        " * spikefuse/export/fixed_point.py). Layer-2 test, in int32 arithmetic:",
        " *     spike = (int32)E - SF_V_Q[k_v] - SF_D_Q[k_d] > SF_THETA_Q",
        " * with E = min(SF_POT_MAX, sum_k w_q[k] * b) the (saturating, unsigned) potential.",
        " * Quantization error (events): " + ", ".join(
            f"{k} {v:.3g}" for k, v in qf.errors.items()) + ".",
        " */",
        "#ifndef SPIKEFUSE_SF_PARAMS_H",
        "#define SPIKEFUSE_SF_PARAMS_H",
        "",
        "#include <stdint.h>",
        "",
        "/* ---- sensor and filter settings ---- */",
        f"#define SF_WIDTH {c.width}          /* W, px */",
        f"#define SF_HEIGHT {c.height}         /* H, px */",
        f"#define SF_SPAN {c.span}            /* s, span neurons per DVS neuron and direction */",
        f"#define SF_BINARIZE {int(c.binarize)}        /* 1: b = min(c, 1) */",
        f"#define SF_POLARITY {polarity_code(c.polarity)}        "
        "/* 0: both, 1: ON (p = 1) only, 2: OFF (p = 0) only */",
        f"#define SF_HIST_BIN {c.hist_bin}        /* beta, px per histogram bin */",
        f"#define SF_N_ROW_BINS {c.n_row_bins}",
        f"#define SF_N_COL_BINS {c.n_col_bins}",
        f"#define SF_MIN_ACTIVITY {c.min_activity}    /* found iff n_s3 >= this */",
        f"#define SF_EPOCH_US {c.epoch_us}       /* tau, us (velocity encoder) */",
        f"#define SF_VELOCITY_STEP_PX {c.velocity_step_px!r} /* Delta_v, px (exactly "
        f"{c.velocity_step_px.hex()}) */",
        f"#define SF_DEPTH_STEP_M {c.depth_step_m!r} /* Delta_d, m (exactly "
        f"{c.depth_step_m.hex()}) */",
        f"#define SF_K_V {c.k_v}             /* last velocity bin */",
        f"#define SF_K_D {c.k_d}             /* last depth bin */",
        "",
        "/* ---- fixed point ---- */",
        f"#define SF_FRAC_BITS {f}",
        f"#define SF_THETA_Q {qf.threshold}        /* floor(theta * 2^F) = "
        f"{deq(qf.threshold)} events */",
        f"#define SF_POT_MAX {g.pot_max}       /* potential saturation (raw), {g.pot_bits} bits "
        "*/",
        f"typedef {g.pot_ctype} sf_pot_t;",
        "",
        "/* ---- kernel geometry (spikefuse.export.hls.HlsGeometry) ---- */",
        f"#define SF_LANES {g.lanes}           /* pixels per scan cycle / per potential word */",
        f"#define SF_WORDS {g.words}          /* words per row = ceil(W / lanes) */",
        f"#define SF_EH_TOUCH {g.eh_touch}        /* words an event's 2H potentials span */",
        f"#define SF_EH_BANKS {g.eh_banks}        /* 2H memories (words of a row, cyclic) */",
        f"#define SF_EH_BANK_WORDS {g.eh_bank_words}  /* words of a row per 2H memory */",
        f"#define SF_EV_BANKS {g.ev_banks}       /* 2V memories (rows, cyclic), >= span */",
        f"#define SF_EV_BANK_ROWS {g.ev_bank_rows}    /* rows per 2V memory */",
        f"#define SF_MAX_EVENTS {g.max_events}  /* event buffer bound per epoch */",
        "",
        "/* ---- tables (raw integers, q / 2^SF_FRAC_BITS events) ---- */",
        _c_array("uint32_t", "SF_W_H", "SF_SPAN", qf.span_h,
                 "2H span kernel: SF_W_H[k] weighs the pixel k px to the left."),
        _c_array("uint32_t", "SF_W_V", "SF_SPAN", qf.span_v,
                 "2V span kernel: SF_W_V[k] weighs the pixel k px below."),
        _c_array("int32_t", "SF_V_Q", "SF_K_V + 1", qf.velocity_table,
                 "Velocity table V[k_v] (monotone, V[0] = 0)."),
        _c_array("int32_t", "SF_D_Q", "SF_K_D + 1", qf.depth_table,
                 "Depth table D[k_d] (monotone; D[0] = inhibition of unknown depth)."),
        "#endif /* SPIKEFUSE_SF_PARAMS_H */",
        "",
    ]
    return "\n".join(lines)


@dataclass(frozen=True)
class HlsExport:
    """What :func:`to_hls` wrote.

    Attributes:
        out_dir: the generation folder.
        header: ``sf_params.h``.
        vectors: golden vector files (filter sources, then fusion).
        quantized: the :class:`~spikefuse.export.fixed_point.QuantizedFilter`.
        max_abs_error: its largest quantization error (events).
        geometry: the kernel geometry.
        summaries: per vector file, what it holds.
    """

    out_dir: Path
    header: Path
    vectors: tuple[Path, ...]
    quantized: QuantizedFilter
    max_abs_error: float
    geometry: HlsGeometry
    summaries: dict


def to_hls(
    source: FilterConfig | object,
    out_dir: str | os.PathLike,
    *,
    frac_bits: int | None = None,
    lanes: int = DEFAULT_LANES,
    span_weights=None,
    vectors: tuple[str, ...] | list[str] = ("random", "synthetic"),
    n_epochs: int = 8,
    seed: int = 0,
    fusion: bool = True,
    fusion_steps: int = 300,
    max_events: int = DEFAULT_MAX_EVENTS,
) -> HlsExport:
    """Writes the kernel header and golden vectors for a filter.

    Args:
        source: a :class:`FilterConfig` (hard-coded filter; kernels all ones unless
            ``span_weights``) or an :class:`~spikefuse.snn.module.EgoMotionFilter` (learned
            weights, quantized).
        out_dir: the generation folder (created).
        frac_bits: fixed-point fractional bits ``F``; ``None``: the smallest exact one
            (:func:`~spikefuse.export.fixed_point.choose_frac_bits`: 0 for the hard-coded
            filter), else 8.
        lanes: pixels per scan cycle (:data:`LANE_CHOICES`).
        span_weights: ``(w_h, w_v)`` with a ``FilterConfig`` source.
        vectors: epoch sources of filter vectors, from :data:`VECTOR_SOURCES` (``"sim"`` runs
            the simulator: seconds at small sensors).
        n_epochs: epochs per source.
        seed: seed of every source.
        fusion: also write ``golden_fusion.txt`` (:func:`~spikefuse.export.golden.
            default_fusion_sequences`).
        fusion_steps: steps per fusion sequence.
        max_events: the kernel's event buffer bound; the vectors must fit.

    Returns:
        :class:`HlsExport`.

    Raises:
        ValueError: for an unknown vector source, bad sizes, or an epoch with more events than
            ``max_events``.
    """
    unknown = set(vectors) - set(VECTOR_SOURCES)
    if unknown:
        raise ValueError(f"unknown vector source(s) {sorted(unknown)}; known: {VECTOR_SOURCES}")
    if not vectors and not fusion:
        raise ValueError("no golden vectors asked for (no vector source and no fusion): the "
                         "testbench would have nothing to check")
    if vectors and int(n_epochs) < 1:
        raise ValueError(f"n_epochs must be ≥ 1; got {n_epochs}")
    if frac_bits is None:
        frac_bits = choose_frac_bits(source, span_weights=span_weights)
    qf, err = quantize_filter(source, frac_bits, span_weights=span_weights)
    geom = geometry(qf, lanes, max_events)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    header = out / "sf_params.h"
    header.write_text(params_header(qf, geom))
    makers = {"random": golden.random_epochs, "synthetic": golden.synthetic_epochs,
              "sim": golden.sim_epochs}
    files, summaries = [], {}
    for name in vectors:
        epochs = makers[name](qf.cfg, n_epochs, seed)
        biggest = max((e.events.size for e in epochs), default=0)
        if biggest > geom.max_events:
            raise ValueError(f"{name} epochs hold up to {biggest} events > max_events "
                             f"{geom.max_events}")
        path = out / f"golden_{name}.txt"
        summaries[path.name] = golden.write_filter_vectors(path, qf, epochs, seed)
        files.append(path)
    if fusion:
        path = out / "golden_fusion.txt"
        summaries[path.name] = golden.write_fusion_vectors(
            path, golden.default_fusion_sequences(seed, fusion_steps, qf.cfg.sensor_size))
        files.append(path)
    for stale in sorted(set(out.glob("golden_*.txt")) - set(files)):
        stale.unlink()  # vectors of an earlier generation would fail against this header
    manifest = {
        "generator": "spikefuse.export.to_hls",
        "config": qf.cfg.to_dict(),
        "frac_bits": qf.frac_bits,
        "raw": {"span_h": qf.span_h, "span_v": qf.span_v, "velocity_table": qf.velocity_table,
                "depth_table": qf.depth_table, "threshold": qf.threshold},
        "quantization_errors": qf.errors,
        "max_abs_error": err,
        "geometry": dataclasses.asdict(geom),
        "vectors": summaries,
    }
    (out / "manifest.json").write_text(json.dumps(manifest, indent=2) + "\n")
    return HlsExport(out, header, tuple(files), qf, err, geom, summaries)


# ---- C-simulation ---------------------------------------------------------------------------


def gxx() -> str | None:
    """The C++ compiler the Makefile will use (``$CXX`` or ``g++``), or ``None`` if absent."""
    return shutil.which(os.environ.get("CXX", "g++"))


def build_csim(gen_dir: str | os.PathLike, build_dir: str | os.PathLike,
               hls_dir: str | os.PathLike = HLS_DIR, timeout_s: float = 300) -> Path:
    """Builds the C-simulation testbench with ``make -C hls build`` for one generation.

    Args:
        gen_dir: the folder holding ``sf_params.h``.
        build_dir: where the binary goes.
        hls_dir: the HLS project (``hls/``).
        timeout_s: compile time limit.

    Returns:
        The testbench binary.

    Raises:
        RuntimeError: when make or the compiler fails (its output in the message).
    """
    gen_dir, build_dir = Path(gen_dir).resolve(), Path(build_dir).resolve()
    proc = subprocess.run(["make", "-s", "-C", str(hls_dir), "build", f"GEN={gen_dir}",
                           f"BUILD={build_dir}"], capture_output=True, text=True,
                          timeout=timeout_s)
    if proc.returncode != 0:
        raise RuntimeError(f"building the testbench failed ({proc.returncode}):\n"
                           f"{proc.stdout}\n{proc.stderr}")
    return build_dir / "tb_spikefuse"


def run_csim(binary: str | os.PathLike, vector_files, timeout_s: float = 600
             ) -> subprocess.CompletedProcess:
    """Runs the testbench on golden vector files.

    Returns:
        The completed process (``returncode`` 0 iff every vector matched; the testbench's report
        on stdout).
    """
    return subprocess.run([str(binary), *[str(v) for v in vector_files]], capture_output=True,
                          text=True, timeout=timeout_s)
