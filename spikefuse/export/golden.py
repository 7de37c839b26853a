"""Golden test vectors for the HLS C-simulation: epochs in, the Python reference's outputs out.

Two text formats, whitespace-separated tokens, read by ``hls/tb/tb_spikefuse.cpp``. Floats are
written as C99 hex floats (``float.hex()``; ``strtod`` reads them back bit for bit).

**Filter vectors** (``spikefuse-golden-filter 1``)::

    spikefuse-golden-filter 1
    params W H span binarize polarity hist_bin min_activity epoch_us v_step d_step frac_bits
           theta_q  n w_h_q…  n w_v_q…  n V_q…  n D_q…          (one line; checked by the testbench
                                                              against the compiled sf_params.h)
    velocity_samples n  (v bin)×n                             (encoder probes)
    depth_samples n  (d bin)×n
    epochs N
    epoch index n_events v_h v_v kv_h kv_v has_depth
    x y p                                                     (×n_events)
    depth_bins_rle n_runs (count value)×n_runs                (only when has_depth)
    expect found x2 y2 n_s3
    row_hist n v…
    col_hist n v…
    maps_rle n_runs (count code)×n_runs                       (code = s_h | s_v<<1 | s3<<2)

``x2``/``y2`` are twice the position (``first + last`` of the maximum bin: exact integers). The
run-length encodings run over the ``H × W`` pixels in row-major order.

**Fusion vectors** (``spikefuse-golden-fusion 2``)::

    spikefuse-golden-fusion 2
    sequences S
    sequence n_steps
    config snn_r anchor_r thr max with_anchor consistent_snn follows inconsistent_anchor
           miss_drops miss_resets max_age_us trust_window trust_min trust_unchecked
                                                             (max / max_age: −1 = None)
    step t_us snn_found snn_x snn_y n_cnn
    cnn frame_t available_t found x y has_box x0 y0 x1 y1 score   (×n_cnn)
    out found x y source suspicion request consistent trusted
    state suspicion has_anchor ax ay anchor_t area has_prev px py trust_checks trust_agreements

Expected outputs come from the Python implementations: :func:`~spikefuse.snn.reference.
algorithm1` (unit kernels) or the float64 :class:`~spikefuse.snn.module.EgoMotionFilter` with
the dequantized kernels (:meth:`~spikefuse.export.fixed_point.QuantizedFilter.module`) on the
quantized config, and :func:`~spikefuse.fusion.tracker.fusion_step`.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import NamedTuple

import numpy as np

from spikefuse.events.types import make_events
from spikefuse.export.fixed_point import QuantizedFilter
from spikefuse.fusion.tracker import CnnResult, FusionConfig, FusionState, fusion_step
from spikefuse.snn.config import (
    FilterConfig,
    FilterOutput,
    depth_bins,
    polarity_code,
    velocity_bin,
)
from spikefuse.snn.reference import algorithm1, counts_from_events

FILTER_MAGIC = "spikefuse-golden-filter 1"
FUSION_MAGIC = "spikefuse-golden-fusion 2"


class GoldenEpoch(NamedTuple):
    """One epoch of filter input.

    Attributes:
        events: structured events (``EVENT_DTYPE``) inside the sensor.
        v_h: horizontal self-velocity, px/s.
        v_v: vertical self-velocity, px/s.
        depth: depth map ``(H, W)`` m, or ``None`` (no depth inhibition).
    """

    events: np.ndarray
    v_h: float
    v_v: float
    depth: np.ndarray | None


class FusionStep(NamedTuple):
    """One step of fusion input (the arguments of :func:`fusion_step` after the state)."""

    snn_found: bool
    snn_position: tuple[float, float]
    t_us: int
    cnn_results: tuple[CnnResult, ...] = ()


def _hex(v: float) -> str:
    return float(v).hex()


def _rle(values: np.ndarray) -> list[int]:
    """Run-length encoding ``[count, value, count, value, …]`` of a flat integer array."""
    v = np.asarray(values).ravel()
    if v.size == 0:
        return []
    cut = np.flatnonzero(np.diff(v)) + 1
    starts = np.concatenate([[0], cut])
    lengths = np.diff(np.concatenate([starts, [v.size]]))
    out = np.empty(2 * starts.size, dtype=np.int64)
    out[0::2] = lengths
    out[1::2] = v[starts]
    return out.tolist()


# ---- epoch sources --------------------------------------------------------------------------


def _sorted_events(rng, xs, ys, ps, t0, epoch_us) -> np.ndarray:
    n = xs.size
    t = np.sort(rng.integers(t0, t0 + epoch_us, n)) if n else np.zeros(0, np.int64)
    order = rng.permutation(n)
    return make_events(t, xs[order], ys[order], ps[order])


def random_epochs(cfg: FilterConfig, n_epochs: int, seed: int = 0) -> list[GoldenEpoch]:
    """Seeded random epochs that exercise every branch of the kernel.

    Each epoch mixes uniform noise, dense rectangles (runs wide and tall enough to survive
    inhibition) and repeated events (several per pixel, for ``binarize=False``), with random
    polarity. Velocities hit every bin, the exact bin edges ``k·Δ_v·1e6/τ`` (and their float
    neighbours), negative values and ``inf``; three epochs in four carry a depth map with unknown
    pixels (0, negative, NaN, ±inf), mostly near (small bins) with values beyond the last bin.
    Epoch 0 is empty.

    Args:
        cfg: the filter settings (sensor, bins).
        n_epochs: number of epochs (≥ 1).
        seed: random seed.

    Returns:
        ``n_epochs`` :class:`GoldenEpoch` tuples.
    """
    if n_epochs < 1:
        raise ValueError(f"n_epochs must be ≥ 1; got {n_epochs}")
    rng = np.random.default_rng(seed)
    h, w, tau = cfg.height, cfg.width, cfg.epoch_us
    v_unit = cfg.velocity_step_px * 1e6 / tau  # px/s per velocity bin
    out = []
    for k in range(n_epochs):
        xs, ys = [], []
        if k > 0:
            m = int(rng.integers(0, max(2, int(h * w * rng.choice([0.01, 0.05, 0.15, 0.4])))))
            xs.append(rng.integers(0, w, m))
            ys.append(rng.integers(0, h, m))
            for _ in range(int(rng.integers(0, 4))):
                x0, y0 = int(rng.integers(0, w)), int(rng.integers(0, h))
                rw = int(rng.integers(1, min(w, 2 * cfg.span + 8) + 1))
                rh = int(rng.integers(1, min(h, 2 * cfg.span + 8) + 1))
                yy, xx = np.mgrid[y0:min(h, y0 + rh), x0:min(w, x0 + rw)]
                keep = rng.random(xx.shape) < rng.uniform(0.6, 1.0)
                xs.append(xx[keep])
                ys.append(yy[keep])
            x = np.concatenate(xs)
            y = np.concatenate(ys)
            dup = rng.random(x.size) < 0.3
            reps = rng.integers(1, 5, int(dup.sum()))
            x = np.concatenate([x, np.repeat(x[dup], reps)])
            y = np.concatenate([y, np.repeat(y[dup], reps)])
        else:
            x = y = np.zeros(0, np.int64)
        p = rng.integers(0, 2, x.size)
        events = _sorted_events(rng, x.astype(np.int64), y.astype(np.int64), p, k * tau, tau)
        vel = []
        for _ in range(2):
            mode = int(rng.choice([0, 0, 0, 1, 2, 3, 4]))
            if mode == 0:
                v = float(rng.uniform(0, min(4, cfg.k_v + 2) * v_unit))
            elif mode == 1:
                v = float(int(rng.integers(0, cfg.k_v + 2)) * v_unit)
            elif mode == 2:
                v = float(np.nextafter(int(rng.integers(1, cfg.k_v + 1)) * v_unit,
                                       rng.choice([-np.inf, np.inf])))
            elif mode == 3:
                v = -float(rng.uniform(0, (cfg.k_v + 2) * v_unit))
            else:
                v = float(rng.choice([0.0, np.inf, -np.inf, 1e300]))
            vel.append(v)
        depth = None
        if rng.random() < 0.75:
            near = rng.uniform(0, 4 * cfg.depth_step_m, (h, w))
            far = rng.uniform(0, (cfg.k_d + 3) * cfg.depth_step_m, (h, w))
            depth = np.where(rng.random((h, w)) < 0.7, near, far)
            u = rng.random((h, w))
            depth[u < 0.10] = np.nan
            depth[(u >= 0.10) & (u < 0.15)] = 0.0
            depth[(u >= 0.15) & (u < 0.18)] = -1.0
            depth[(u >= 0.18) & (u < 0.19)] = np.inf
            depth[(u >= 0.19) & (u < 0.20)] = -np.inf
        out.append(GoldenEpoch(events, vel[0], vel[1], depth))
    return out


def synthetic_epochs(cfg: FilterConfig, n_epochs: int, seed: int = 0,
                     velocity_px_s: tuple[float, float] = (1500.0, 900.0)) -> list[GoldenEpoch]:
    """Epochs of :func:`~spikefuse.snn.synthetic.render_scene`: a textured background moving at
    ``velocity_px_s`` and a bouncing textured prey disk, with a fixed depth ramp (1 m at the
    top row to ``K_d + 2`` bins at the bottom) so the depth table takes part.

    Args:
        cfg: the filter settings.
        n_epochs: number of epochs.
        seed: scene seed.
        velocity_px_s: background velocity ``(v_x, v_y)`` px/s.

    Returns:
        ``n_epochs`` :class:`GoldenEpoch` tuples (self-velocity from the recording).
    """
    from spikefuse.snn.streaming import epoch_inputs
    from spikefuse.snn.synthetic import SceneConfig, render_scene

    h, w = cfg.height, cfg.width
    scene = render_scene(SceneConfig(
        width=w, height=h, duration_us=n_epochs * cfg.epoch_us + 1,
        velocity_px_s=tuple(velocity_px_s), prey=True,
        prey_radius_px=max(2.0, min(w, h) / 8), seed=seed))
    ramp = np.linspace(1.0, (cfg.k_d + 2) * cfg.depth_step_m, h)[:, None] * np.ones((1, w))
    out = []
    for ep, v_h, v_v, _ in epoch_inputs(scene.recording, cfg.epoch_us):
        out.append(GoldenEpoch(np.array(ep.events), float(v_h), float(v_v), ramp))
        if len(out) == n_epochs:
            break
    return out


def sim_epochs(cfg: FilterConfig, n_epochs: int, seed: int = 0, *, hfov_deg: float = 20.0,
               yaw_rate_rad_s: float = 3.0, world: str = "sparse-forest") -> list[GoldenEpoch]:
    """Epochs of a :func:`~spikefuse.sim.simulate.simulate` run: DVS events of the ray-cast
    world, the recorded self-velocity and depth maps, sampled and held at each epoch's start
    (:func:`~spikefuse.snn.streaming.epoch_inputs`).

    A narrow field of view and a fast constant yaw make the self-velocity span several bins on a
    small sensor.

    Args:
        cfg: the filter settings (the sensor size and epoch are the simulation's).
        n_epochs: number of epochs.
        seed: simulation seed.
        hfov_deg: horizontal field of view (deg).
        yaw_rate_rad_s: predator yaw rate (rad/s).
        world: a shipped world.

    Returns:
        ``n_epochs`` :class:`GoldenEpoch` tuples.
    """
    from spikefuse.sim.predator import MotionProgram
    from spikefuse.sim.simulate import SimConfig, simulate
    from spikefuse.snn.streaming import epoch_inputs

    sim = SimConfig(width=cfg.width, height=cfg.height, world=world, seed=seed,
                    seconds=(n_epochs + 1) * cfg.epoch_us * 1e-6, hfov_deg=hfov_deg,
                    epoch_us=cfg.epoch_us,
                    predator=MotionProgram(kind="constant-yaw", yaw_rate_rad_s=yaw_rate_rad_s))
    rec = simulate(sim, progress=False)
    out = []
    for ep, v_h, v_v, depth in epoch_inputs(rec, cfg.epoch_us):
        out.append(GoldenEpoch(np.array(ep.events), float(v_h), float(v_v),
                               None if depth is None else np.array(depth, dtype=np.float64)))
        if len(out) == n_epochs:
            break
    return out


# ---- expected outputs -----------------------------------------------------------------------


def reference_output(qf: QuantizedFilter, epoch: GoldenEpoch) -> FilterOutput:
    """The Python reference's output for one epoch of the quantized filter.

    :func:`~spikefuse.snn.reference.algorithm1` on ``qf.cfg`` when both kernels are all ones,
    else the float64 :class:`~spikefuse.snn.module.EgoMotionFilter` with the dequantized kernels
    (both exact for the fixed-point values, see :mod:`spikefuse.export.fixed_point`).

    Returns:
        :class:`FilterOutput` of numpy arrays with the layer maps.
    """
    cfg = qf.cfg
    counts = counts_from_events(epoch.events, cfg)
    if qf.unit_kernels:
        return algorithm1(counts, epoch.v_h, epoch.v_v, epoch.depth, cfg)
    import torch

    module = qf.module()
    d = None if epoch.depth is None else torch.from_numpy(
        np.asarray(epoch.depth, dtype=np.float64))[None, None]
    with torch.no_grad():
        out = module(torch.from_numpy(counts.astype(np.int64))[None, None],
                     torch.tensor([[epoch.v_h, epoch.v_v]], dtype=torch.float64), d)
    return FilterOutput(
        out.position[0].numpy(), bool(out.found[0]), out.row_hist[0].numpy().astype(np.int64),
        out.col_hist[0].numpy().astype(np.int64), out.s_h[0, 0].numpy() > 0,
        out.s_v[0, 0].numpy() > 0, out.s3[0, 0].numpy() > 0)


def _params_line(qf: QuantizedFilter) -> str:
    c = qf.cfg
    parts = [c.width, c.height, c.span, int(c.binarize), polarity_code(c.polarity), c.hist_bin,
             c.min_activity, c.epoch_us, _hex(c.velocity_step_px), _hex(c.depth_step_m),
             qf.frac_bits, qf.threshold]
    for table in (qf.span_h, qf.span_v, qf.velocity_table, qf.depth_table):
        parts += [len(table), *table]
    return "params " + " ".join(str(p) for p in parts)


def encoder_samples(cfg: FilterConfig, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Probe values for the velocity and depth encoders: every bin edge, its float neighbours,
    ``0``, negative, ``±inf``, NaN (depth) and random values.

    Returns:
        ``(velocities, depths)`` float64 arrays.
    """
    rng = np.random.default_rng(seed)
    v_unit = cfg.velocity_step_px * 1e6 / cfg.epoch_us
    edges = np.arange(cfg.k_v + 2) * v_unit
    vel = np.concatenate([edges, np.nextafter(edges, -np.inf), np.nextafter(edges, np.inf),
                          -edges, [np.inf, -np.inf, 1e300, 5e-324],
                          rng.uniform(0, (cfg.k_v + 2) * v_unit, 32)])
    d_edges = np.arange(cfg.k_d + 2) * cfg.depth_step_m
    dep = np.concatenate([d_edges, np.nextafter(d_edges, -np.inf), np.nextafter(d_edges, np.inf),
                          [0.0, -0.0, -1.0, np.nan, np.inf, -np.inf, 1e300, 5e-324],
                          rng.uniform(0, (cfg.k_d + 3) * cfg.depth_step_m, 32)])
    return vel, dep


def _depth_bins_of(values: np.ndarray, cfg: FilterConfig) -> np.ndarray:
    """:func:`depth_bins` of arbitrary values (packed into ``(H, W)`` maps)."""
    n = cfg.height * cfg.width
    out = []
    for i in range(0, values.size, n):
        chunk = np.zeros(n)
        part = values[i:i + n]
        chunk[:part.size] = part
        out.append(depth_bins(chunk.reshape(cfg.height, cfg.width), cfg).ravel()[:part.size])
    return np.concatenate(out)


def write_filter_vectors(path: str | os.PathLike, qf: QuantizedFilter,
                         epochs: Iterable[GoldenEpoch], seed: int = 0) -> dict:
    """Writes golden filter vectors (format in the module docstring).

    Args:
        path: the file to write.
        qf: the quantized filter the kernel is built for.
        epochs: the inputs; expected outputs by :func:`reference_output`.
        seed: seed of the encoder probes.

    Returns:
        Summary: ``{"epochs", "events", "found", "n_s3", "kv_bins", "with_depth"}``.

    Raises:
        ValueError: when an event lies outside the sensor or a velocity is NaN.
    """
    cfg = qf.cfg
    lines = [FILTER_MAGIC, _params_line(qf)]
    vel, dep = encoder_samples(cfg, seed)
    v_bins = [velocity_bin(v, cfg) for v in vel]
    d_bins = _depth_bins_of(dep, cfg)
    lines.append(f"velocity_samples {vel.size} " + " ".join(
        f"{_hex(v)} {b}" for v, b in zip(vel, v_bins, strict=True)))
    lines.append(f"depth_samples {dep.size} " + " ".join(
        f"{_hex(d)} {int(b)}" for d, b in zip(dep, d_bins, strict=True)))
    body = []
    summary = {"epochs": 0, "events": 0, "found": 0, "n_s3": 0, "kv_bins": set(),
               "with_depth": 0}
    for idx, ep in enumerate(epochs):
        ev = ep.events
        if ev.size and (int(ev["x"].max()) >= cfg.width or int(ev["y"].max()) >= cfg.height):
            raise ValueError(f"epoch {idx}: events outside the {cfg.sensor_size} sensor")
        kh, kv = velocity_bin(ep.v_h, cfg), velocity_bin(ep.v_v, cfg)
        out = reference_output(qf, ep)
        has_depth = ep.depth is not None
        body.append(f"epoch {idx} {ev.size} {_hex(ep.v_h)} {_hex(ep.v_v)} {kh} {kv} "
                    f"{int(has_depth)}")
        if ev.size:
            xyp = np.column_stack([ev["x"].astype(np.int64), ev["y"].astype(np.int64),
                                   ev["p"].astype(np.int64)])
            body.append("\n".join(" ".join(map(str, r)) for r in xyp.tolist()))
        if has_depth:
            rle = _rle(depth_bins(ep.depth, cfg))
            body.append(f"depth_bins_rle {len(rle) // 2} " + " ".join(map(str, rle)))
        first_c = int(np.argmax(out.col_hist)) * cfg.hist_bin
        first_r = int(np.argmax(out.row_hist)) * cfg.hist_bin
        x2 = first_c + min(first_c + cfg.hist_bin, cfg.width) - 1
        y2 = first_r + min(first_r + cfg.hist_bin, cfg.height) - 1
        assert x2 == 2 * out.position[0] and y2 == 2 * out.position[1]
        n_s3 = int(np.asarray(out.row_hist).sum())
        body.append(f"expect {int(out.found)} {x2} {y2} {n_s3}")
        body.append(f"row_hist {len(out.row_hist)} " + " ".join(
            str(int(v)) for v in out.row_hist))
        body.append(f"col_hist {len(out.col_hist)} " + " ".join(
            str(int(v)) for v in out.col_hist))
        code = (np.asarray(out.s_h, dtype=np.int64) | (np.asarray(out.s_v, np.int64) << 1)
                | (np.asarray(out.s3, np.int64) << 2))
        rle = _rle(code)
        body.append(f"maps_rle {len(rle) // 2} " + " ".join(map(str, rle)))
        summary["epochs"] += 1
        summary["events"] += int(ev.size)
        summary["found"] += int(out.found)
        summary["n_s3"] += n_s3
        summary["kv_bins"].update((kh, kv))
        summary["with_depth"] += int(has_depth)
    lines.append(f"epochs {summary['epochs']}")
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Path(path).write_text("\n".join(lines + body) + "\n")
    summary["kv_bins"] = sorted(summary["kv_bins"])
    return summary


# ---- fusion ---------------------------------------------------------------------------------


def random_fusion_steps(n_steps: int, seed: int = 0, sensor_size: tuple[int, int] = (640, 480),
                        epoch_us: int = 3780) -> list[FusionStep]:
    """A seeded random fusion sequence: an SNN position that random-walks with jumps and
    dropouts, CNN results (detections with boxes, misses) arriving every few steps, sometimes two
    in one step.

    Args:
        n_steps: number of steps.
        seed: random seed.
        sensor_size: ``(W, H)`` px of the positions.
        epoch_us: µs between steps.

    Returns:
        The steps.
    """
    rng = np.random.default_rng(seed)
    w, h = sensor_size
    pos = np.array([w / 2, h / 2])
    steps = []
    for k in range(n_steps):
        t = (k + 1) * epoch_us
        if rng.random() < 0.1:
            pos = rng.uniform([0, 0], [w, h])
        else:
            pos = np.clip(pos + rng.normal(0, 40, 2), 0, [w - 1, h - 1])
        found = bool(rng.random() < 0.8)
        snn = (float(pos[0]), float(pos[1])) if found else (0.0, 0.0)
        cnn = []
        for _ in range(int(rng.choice([0, 0, 0, 0, 1, 1, 2]))):
            frame_t = int(t - rng.integers(0, 5 * epoch_us))
            if rng.random() < 0.7:
                c = pos + rng.normal(0, 60, 2)
                bw, bh = rng.uniform(5, 120, 2)
                box = (float(c[0] - bw / 2), float(c[1] - bh / 2), float(c[0] + bw / 2),
                       float(c[1] + bh / 2))
                cnn.append(CnnResult(frame_t, t, True, (float(c[0]), float(c[1])), box,
                                     float(rng.random())))
            else:
                cnn.append(CnnResult(frame_t, t, False))
        steps.append(FusionStep(found, snn, t, tuple(cnn)))
    return steps


def _opt(v) -> str:
    return "-1" if v is None else str(int(v))


def fusion_config_line(config: FusionConfig) -> str:
    """The ``config`` line of a fusion sequence."""
    return " ".join([
        "config", _hex(config.snn_radius_px), _hex(config.anchor_radius_px),
        str(int(config.suspicion_threshold)), _opt(config.suspicion_max),
        str(int(config.suspicion_with_anchor)), str(int(config.consistent_output == "snn")),
        str(int(config.anchor_follows_snn)), str(int(config.inconsistent_output == "anchor")),
        str(int(config.miss_drops_anchor)), str(int(config.miss_resets_suspicion)),
        _opt(config.anchor_max_age_us), str(int(config.trust_window)),
        str(int(config.trust_min_agreements)), str(int(config.trust_unchecked))])


def _xy(p) -> str:
    return "nan nan" if p is None else f"{_hex(p[0])} {_hex(p[1])}"


def write_fusion_vectors(path: str | os.PathLike,
                         sequences: Sequence[tuple[FusionConfig, Sequence[FusionStep]]]) -> dict:
    """Writes golden fusion vectors: each sequence replayed through :func:`fusion_step` from the
    initial state, the output and the state after every step.

    Args:
        path: the file to write.
        sequences: ``(config, steps)`` pairs.

    Returns:
        Summary ``{"sequences", "steps", "sources": {name: count}, "requests"}``.
    """
    lines = [FUSION_MAGIC, f"sequences {len(sequences)}"]
    sources = {0: 0, 1: 0, 2: 0}
    requests = 0
    n = 0
    for config, steps in sequences:
        lines.append(f"sequence {len(steps)}")
        lines.append(fusion_config_line(config))
        state = FusionState()
        for st in steps:
            state, out = fusion_step(state, st.snn_found, st.snn_position, st.t_us, config,
                                     st.cnn_results)
            lines.append(f"step {int(st.t_us)} {int(st.snn_found)} {_xy(st.snn_position)} "
                         f"{len(st.cnn_results)}")
            for c in st.cnn_results:
                box = c.box if c.box is not None else (0.0, 0.0, 0.0, 0.0)
                lines.append(f"cnn {int(c.frame_t_us)} {int(c.available_t_us)} {int(c.found)} "
                             f"{_xy(c.position)} {int(c.box is not None)} "
                             + " ".join(_hex(b) for b in box) + f" {_hex(c.score)}")
            pos = out.position if out.found else None
            lines.append(f"out {int(out.found)} {_xy(pos)} {out.source} {out.suspicion} "
                         f"{int(out.request_cnn)} {int(out.snn_consistent)} "
                         f"{int(out.snn_trusted)}")
            lines.append(f"state {state.suspicion} {int(state.anchor is not None)} "
                         f"{_xy(state.anchor)} {int(state.anchor_t_us)} "
                         f"{_hex(state.anchor_area_px2)} {int(state.prev_snn is not None)} "
                         f"{_xy(state.prev_snn)} {state.trust_checks} "
                         f"{state.trust_agreements}")
            sources[out.source] += 1
            requests += int(out.request_cnn)
            n += 1
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Path(path).write_text("\n".join(lines) + "\n")
    return {"sequences": len(sequences), "steps": n,
            "sources": {["none", "snn", "anchor"][k]: v for k, v in sources.items()},
            "requests": requests}


def default_fusion_sequences(seed: int = 0, n_steps: int = 300,
                             sensor_size: tuple[int, int] = (640, 480)
                             ) -> list[tuple[FusionConfig, list[FusionStep]]]:
    """Random sequences under several :class:`FusionConfig` variants (default; pseudo-code
    output; no output when inconsistent; anchor ageing; no cap; misses keep the anchor;
    suspicion frozen while anchored; misses reset the suspicion; the SNN-trust check).

    Returns:
        ``(config, steps)`` pairs.
    """
    configs = [
        FusionConfig(),
        FusionConfig(consistent_output="anchor", anchor_follows_snn=False, snn_radius_px=60.0),
        FusionConfig(inconsistent_output="none", anchor_max_age_us=20_000,
                     suspicion_threshold=2, suspicion_max=None),
        FusionConfig(miss_drops_anchor=False, suspicion_with_anchor=False,
                     anchor_radius_px=45.5, suspicion_threshold=0, suspicion_max=3),
        FusionConfig(miss_resets_suspicion=True, suspicion_threshold=1, suspicion_max=4),
        FusionConfig(trust_window=3, trust_min_agreements=2, anchor_radius_px=60.0,
                     suspicion_threshold=1),
        FusionConfig(trust_window=32, trust_min_agreements=9, trust_unchecked=False,
                     anchor_radius_px=60.0, suspicion_threshold=1),
    ]
    return [(c, random_fusion_steps(n_steps, seed + i, sensor_size))
            for i, c in enumerate(configs)]
