"""The ego-motion filter as a torch module: hard-coded (the paper's SNN) or learnable.

:class:`EgoMotionFilter` evaluates one epoch of docs/design.md's "The ego-motion filter (exact
semantics)" on a batch of count frames, with the four layers as tensor operations:

1. **DVS neurons**: ``b = min(c, 1)`` (binarize) or ``b = c``;
2. **span neurons 2H / 2V**: fixed sparse convolutions, a ``(1, s)`` kernel for 2H
   (``E_h[y, x] = Σ_{k<s} w_h[k]·b[y, x−k]``, zero padding ``s−1`` on the left) and an ``(s, 1)``
   kernel for 2V (``E_v[y, x] = Σ_{k<s} w_v[k]·b[y+k, x]``, zero padding ``s−1`` at the bottom);
   inhibition from the velocity encoder (a thermometer of ``K_v`` neurons, read as the table
   lookup ``V[bin(v)]``) and the per-pixel depth encoder (``D[bin(depth)]``); spikes through a
   surrogate-gradient Heaviside (:class:`~spikefuse.snn.surrogate.SurrogateSpike`, snntorch's
   strict ``U − θ > 0``);
3. **AND**: ``S3 = S_h · S_v``;
4. **position neurons**: row / column histograms of ``S3`` in bins of ``β`` px, the centres of the
   first maximal bins, ``found = ΣS3 ≥ min_activity``.

Why one integrate-and-fire step per epoch is exact: a layer-2 neuron is IF with no leak, reset to
0 at the epoch start (and after each spike); its inhibition ``I = I_v + I_d`` is applied from the
epoch start and every event adds a weight ``w ≥ 0``. The membrane therefore starts at ``−I``
(ordered as ``(0 − I_v) − I_d``) and never decreases within the epoch, so its running value
exceeds ``θ`` at some moment iff its final value ``E − I`` does; a reset after a spike only lowers
the membrane *after* the first spike, which cannot undo "spiked at least once". Hence
``S = [(E − I_v) − I_d > θ]``, which is one IF step with input ``E`` and inhibition ``I``:
``U = (E − I_v) − I_d``, ``S = Heaviside(U − θ)``. For finite IEEE floats ``U − θ > 0`` iff
``U > θ`` (gradual underflow makes the difference of two distinct floats non-zero), so this is
bit-identical to :func:`~spikefuse.snn.config.layer2_spikes`. The constraint ``w ≥ 0`` of the
learnable form keeps the argument valid.

Numeric dtype: float64 by default. Every value the filter compares — ``E`` (integer sums of
counts times integer weights), the tables, ``θ`` — is then computed exactly as the reference
does (same operations, same order, float64), so the outputs are bit-identical to
:func:`~spikefuse.snn.reference.algorithm1` for integer *and* non-integer tables and
thresholds, and for unbinarized counts up to ``2**53``. float32 (``dtype=torch.float32`` or
``module.float()``) is also exact for integer-valued weights, tables and ``θ`` while the sums
stay below ``2**24``; float tables or thresholds then round to float32 and may flip comparisons
at the margin (and on CUDA, float32 convolutions may run in TF32 unless
``torch.backends.cudnn.allow_tf32`` is off; float64 never does). Measured cost of float64
(640×480, s = 10, β = 10, with depth, forward under ``no_grad``, one CPU thread, CPU time, min
of 5 on a shared 2-core x86 machine): B = 1: 24 ms vs 17 ms in float32; B = 8: 284 ms vs
167 ms — about 1.4–1.7×, which buys exactness for every config, so float64 is the default.

Span convolutions: ``excitation="shift"`` (default) evaluates each span kernel as ``s``
shifted, weighted adds (``torch.addcmul``, taps in order ``k = 0 … s−1``); ``"conv"`` uses
``conv2d`` with the ``(1, s)`` / ``(s, 1)`` kernels (one ``Conv`` node when exported). Both
are the same sparse convolution and agree bit for bit for integer weights; on CPU the shift
form is faster (same benchmark: B = 1 24 vs 31 ms, B = 8 284 vs 480 ms in float64; float64
``conv2d`` takes PyTorch's slow im2col path).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from spikefuse.snn.config import FilterConfig, FilterOutput, bin_centers
from spikefuse.snn.surrogate import SurrogateSpike

EXCITATIONS = ("shift", "conv")
"""How :class:`EgoMotionFilter` evaluates the span convolutions (same function, see
``EgoMotionFilter(excitation=...)``)."""


def velocity_bins(velocity: torch.Tensor, cfg: FilterConfig) -> torch.Tensor:
    """Velocity bins, element-wise: the exact tensor equivalent of
    :func:`spikefuse.snn.config.velocity_bin`.

    ``min(K_v, floor(((|v| · epoch_us) / 1e6) / Δ_v))`` in float64, in that operation order
    (``±inf`` → ``K_v``).

    Args:
        velocity: self-velocity components in px/s, any shape; converted to float64. Must not
            hold NaN (checked by the caller).
        cfg: the filter settings.

    Returns:
        int64 tensor of the same shape, bins in ``0 … K_v``.
    """
    d = velocity.to(torch.float64).abs() * float(cfg.epoch_us) / 1e6 / cfg.velocity_step_px
    return torch.clamp(torch.floor(d), max=float(cfg.k_v)).to(torch.int64)


def depth_bins(depth: torch.Tensor, cfg: FilterConfig) -> torch.Tensor:
    """Depth bins, element-wise: the exact tensor equivalent of
    :func:`spikefuse.snn.config.depth_bins`.

    ``min(K_d, floor(depth / Δ_d))`` in float64; depth that is 0, negative or non-finite is
    unknown and takes bin 0.

    Args:
        depth: depth in m, any shape and real dtype (converted to float64).
        cfg: the filter settings.

    Returns:
        int64 tensor of the same shape, bins in ``0 … K_d``.
    """
    d = depth.to(torch.float64)
    known = torch.isfinite(d) & (d > 0)
    q = torch.clamp(torch.floor(torch.where(known, d, 0.0) / cfg.depth_step_m),
                    max=float(cfg.k_d))
    return torch.where(known, q, 0.0).to(torch.int64)


def _nonneg(raw: torch.Tensor) -> torch.Tensor:
    """``max(raw, 0)`` whose gradient also passes at exactly 0 (so a weight at 0 can grow back)."""
    return torch.where(raw >= 0, raw, torch.zeros_like(raw))


def _monotone_table(first: torch.Tensor, rest: torch.Tensor) -> torch.Tensor:
    """Table ``T = cummax([T0, rest])``: monotone non-decreasing and ≥ ``T0 ≥ 0``.

    A monotone input is returned unchanged (bit for bit), so any initial table reproduces
    exactly. ``torch.cummax`` reports the *last* index among equal values (relied upon, and
    tested in ``tests/snn/test_module.py``), so on a plateau each entry's gradient reaches its
    own raw value; an entry pushed below its predecessor is
    held at the predecessor's value (and its gradient goes to the predecessor) until it rises
    again.
    """
    return torch.cummax(torch.cat([first, rest]), dim=0).values


class EgoMotionFilter(nn.Module):
    """One epoch of the ego-motion filter (the four-layer SNN), batched, optionally learnable.

    Hard-coded (``learnable=False``, the paper's network): the span kernels (``w = 1`` unless
    ``span_weights`` is given), the velocity and depth tables and ``θ`` are buffers.
    Learnable (``learnable=True``): the same quantities become ``nn.Parameter``s, used through
    constraints that the forward pass applies every call:

    - span kernels: only the ``s`` taps exist (the parameters have shape ``(s,)``; the
      ``(1, s)`` / ``(s, 1)`` convolutions are built from them, so the sparse support cannot
      change); effective weight ``w = max(raw, 0)`` (excitatory ≥ 0; the gradient passes at
      exactly 0), initial raw 1;
    - tables: ``V = cummax([V0, raw_1 … raw_K])`` (monotone non-decreasing, ≥ 0); entry 0 is a
      buffer fixed at its initial value (``V[0] = 0`` = no inhibition at rest; ``D[0]`` is the
      inhibition of unknown depth); initial raw = the table itself, which ``cummax`` returns
      unchanged, so the initial table reproduces exactly for any (even non-integer) table;
    - ``θ``: free (any sign). A negative ``θ`` makes a neuron without input spike
      (``0 > θ``), exactly as the semantics say.

    The state_dict keys are the same in both modes (``span_h_raw``, ``span_v_raw``,
    ``velocity_table_first``, ``velocity_table_raw``, ``depth_table_first``,
    ``depth_table_raw``, ``threshold_raw``), so a learned state loads into a hard-coded module
    and vice versa. With the initial values both modes compute the same function bit for bit;
    the surrogate only changes the backward pass.

    The module holds no snntorch neuron object: snntorch neurons store an unpicklable closure
    as ``spike_grad`` and register themselves in a class-level list; the spike is instead
    snntorch's surrogate ``autograd.Function`` behind the picklable
    :class:`~spikefuse.snn.surrogate.SurrogateSpike`, applied once per epoch (see the module
    docstring for why one IF step is exact).

    Args:
        cfg: the filter settings (``polarity`` is applied by whoever builds the counts, e.g.
            :func:`~spikefuse.snn.reference.counts_from_events`).
        learnable: make kernels, tables and ``θ`` parameters.
        span_weights: optional initial kernels ``(w_h, w_v)``, each ``s`` finite values ≥ 0
            (``w_h[k]`` weighs the pixel ``k`` px to the left, ``w_v[k]`` the pixel ``k`` px
            below); default all ones. Kernels are not part of :class:`FilterConfig`.
        surrogate: the spike function; default ``SurrogateSpike("fast_sigmoid", slope=1.0)``
            (membrane in events; a neuron one event from threshold gets gradient 1/4). Any
            module mapping ``U − θ`` to 0/1 spikes with ``> 0`` semantics will do; keep it a
            top-level class so the filter pickles.
        excitation: ``"shift"`` or ``"conv"`` — how the span convolutions are evaluated (same
            function; see the module docstring).
        dtype: floating dtype of weights and computation (default float64; see the module
            docstring). ``module.float()`` / ``.double()`` switch it later.
        device: where the buffers and parameters live.

    Raises:
        ValueError: on a non-``FilterConfig`` ``cfg`` or bad ``span_weights`` / ``dtype``.
    """

    def __init__(
        self,
        cfg: FilterConfig,
        learnable: bool = False,
        *,
        span_weights: tuple[Sequence[float], Sequence[float]] | None = None,
        surrogate: nn.Module | None = None,
        excitation: str = "shift",
        dtype: torch.dtype = torch.float64,
        device: torch.device | str | None = None,
    ):
        super().__init__()
        if not isinstance(cfg, FilterConfig):
            raise ValueError(f"cfg must be a FilterConfig; got {type(cfg).__name__}")
        if not (isinstance(dtype, torch.dtype) and dtype.is_floating_point):
            raise ValueError(f"dtype must be a floating torch dtype; got {dtype!r}")
        if excitation not in EXCITATIONS:
            raise ValueError(f"excitation must be one of {EXCITATIONS}; got {excitation!r}")
        self.cfg = cfg
        self.learnable = bool(learnable)
        self.excitation = excitation
        self.spike = SurrogateSpike() if surrogate is None else surrogate
        s = cfg.span
        kw = {"dtype": dtype, "device": device}
        if span_weights is None:
            w_h = torch.ones(s, **kw)
            w_v = torch.ones(s, **kw)
        else:
            w_h, w_v = (self._check_span_weights(w, name, s, kw)
                        for w, name in zip(span_weights, ("w_h", "w_v"), strict=True))
        v_table = torch.tensor(cfg.velocity_table, **kw)
        d_table = torch.tensor(cfg.depth_table, **kw)
        trainable = {
            "span_h_raw": w_h,
            "span_v_raw": w_v,
            "velocity_table_raw": v_table[1:].clone(),
            "depth_table_raw": d_table[1:].clone(),
            "threshold_raw": torch.tensor(cfg.threshold, **kw),
        }
        for name, value in trainable.items():
            if self.learnable:
                self.register_parameter(name, nn.Parameter(value))
            else:
                self.register_buffer(name, value)
        self.register_buffer("velocity_table_first", v_table[:1].clone())
        self.register_buffer("depth_table_first", d_table[:1].clone())
        self.register_buffer(
            "row_centers", torch.from_numpy(bin_centers(cfg.height, cfg.hist_bin)).to(**kw),
            persistent=False)
        self.register_buffer(
            "col_centers", torch.from_numpy(bin_centers(cfg.width, cfg.hist_bin)).to(**kw),
            persistent=False)

    @staticmethod
    def _check_span_weights(w, name: str, s: int, kw: dict) -> torch.Tensor:
        t = torch.as_tensor(np.asarray(w, dtype=np.float64)).to(**kw).clone()
        if t.shape != (s,):
            raise ValueError(f"span_weights {name} must have shape ({s},) (one weight per tap); "
                             f"got {tuple(t.shape)}")
        if not bool(torch.isfinite(t).all()) or bool((t < 0).any()):
            raise ValueError(f"span_weights {name} must be finite and ≥ 0 (excitatory); got "
                             f"{t.tolist()}")
        return t

    # ---- effective (constrained) parameters -----------------------------------------------

    @property
    def dtype(self) -> torch.dtype:
        """The floating dtype the filter computes in (that of its weights)."""
        return self.span_h_raw.dtype

    @property
    def span_weights(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Effective span kernels ``(w_h, w_v)``, each ``(s,)``, ≥ 0 (graph-connected)."""
        return _nonneg(self.span_h_raw), _nonneg(self.span_v_raw)

    @property
    def velocity_table(self) -> torch.Tensor:
        """Effective velocity table ``V[0 … K_v]`` (monotone, ≥ 0, graph-connected)."""
        return _monotone_table(self.velocity_table_first, self.velocity_table_raw)

    @property
    def depth_table(self) -> torch.Tensor:
        """Effective depth table ``D[0 … K_d]`` (monotone, ≥ 0, graph-connected)."""
        return _monotone_table(self.depth_table_first, self.depth_table_raw)

    @property
    def threshold(self) -> torch.Tensor:
        """Effective threshold ``θ`` (0-dim, unconstrained)."""
        return self.threshold_raw

    def effective_parameters(self) -> dict[str, torch.Tensor]:
        """The constrained values the forward pass uses, detached copies.

        Returns:
            ``{"span_h": (s,), "span_v": (s,), "velocity_table": (K_v+1,),
            "depth_table": (K_d+1,), "threshold": ()}``.
        """
        w_h, w_v = self.span_weights
        values = {"span_h": w_h, "span_v": w_v, "velocity_table": self.velocity_table,
                  "depth_table": self.depth_table, "threshold": self.threshold}
        return {k: v.detach().clone() for k, v in values.items()}

    def to_config(self, check_kernels: bool = True) -> FilterConfig:
        """A :class:`FilterConfig` holding the current (learned) tables and ``θ``, exactly.

        The tables and ``θ`` are copied as exact Python floats (no rounding); every other field
        is the construction config's. Span kernels have no place in ``FilterConfig`` (its
        semantics fix ``w = 1``), so the config reproduces this module only while both kernels
        are all ones.

        Args:
            check_kernels: raise when the kernels are not all ones (pass ``False`` to get the
                tables anyway; the kernels are then lost — read them from
                :attr:`span_weights`).

        Returns:
            The config.

        Raises:
            ValueError: when ``check_kernels`` and a kernel weight differs from 1, or the
                learned values are not a valid config (e.g. a non-finite ``θ``).
        """
        p = self.effective_parameters()
        if check_kernels:
            for name in ("span_h", "span_v"):
                if not bool((p[name] == 1).all()):
                    raise ValueError(
                        f"the {name} kernel is {p[name].tolist()}, not all ones: FilterConfig "
                        "cannot hold span kernels (pass check_kernels=False to drop them)")
        return dataclasses.replace(
            self.cfg,
            threshold=float(p["threshold"]),
            velocity_table=tuple(float(v) for v in p["velocity_table"].tolist()),
            depth_table=tuple(float(v) for v in p["depth_table"].tolist()),
        )

    # ---- input checks ---------------------------------------------------------------------

    def _check_counts(self, counts) -> torch.Tensor:
        cfg = self.cfg
        if isinstance(counts, np.ndarray):
            counts = torch.from_numpy(counts)
        if not isinstance(counts, torch.Tensor):
            raise ValueError(f"counts must be a tensor (B, 1, H, W); got {type(counts).__name__}")
        if counts.dim() != 4 or counts.shape[1] != 1 or tuple(counts.shape[2:]) != (
                cfg.height, cfg.width):
            raise ValueError(f"counts must have shape (B, 1, {cfg.height}, {cfg.width}) "
                             f"(B, 1, H, W); got {tuple(counts.shape)}")
        if counts.is_complex() or not (counts.dtype.is_floating_point or counts.dtype in (
                torch.bool, torch.uint8, torch.int8, torch.int16, torch.int32, torch.int64)):
            raise ValueError(f"counts must be a real tensor; got dtype {counts.dtype}")
        if counts.numel():
            if counts.dtype.is_floating_point and not bool(torch.isfinite(counts).all()):
                raise ValueError("counts hold non-finite values")
            if counts.dtype != torch.bool and bool((counts < 0).any()):
                raise ValueError("counts must be non-negative (events per pixel)")
        return counts.to(device=self.span_h_raw.device, dtype=self.dtype)

    def _check_velocity(self, velocity, batch: int) -> torch.Tensor:
        v = torch.as_tensor(velocity)
        if v.is_complex() or v.dtype == torch.bool:
            raise ValueError(f"velocity must be real (v_h, v_v) in px/s; got dtype {v.dtype}")
        if tuple(v.shape) != (batch, 2):
            raise ValueError(f"velocity must have shape ({batch}, 2) (B, (v_h, v_v)) in px/s; "
                             f"got {tuple(v.shape)}")
        v = v.to(device=self.span_h_raw.device, dtype=torch.float64)
        if bool(torch.isnan(v).any()):
            raise ValueError("self-velocity is NaN")
        return v

    def _check_depth(self, depth, batch: int) -> torch.Tensor | None:
        if depth is None:
            return None
        cfg = self.cfg
        d = torch.from_numpy(depth) if isinstance(depth, np.ndarray) else depth
        if not isinstance(d, torch.Tensor):
            raise ValueError(f"depth must be a tensor (B, 1, H, W) in m or None; got "
                             f"{type(depth).__name__}")
        if tuple(d.shape) != (batch, 1, cfg.height, cfg.width):
            raise ValueError(f"depth must have shape ({batch}, 1, {cfg.height}, {cfg.width}) "
                             f"(B, 1, H, W) in m; got {tuple(d.shape)}")
        if d.is_complex() or d.dtype == torch.bool:
            raise ValueError(f"depth must be real (m); got dtype {d.dtype}")
        return d.to(device=self.span_h_raw.device)

    # ---- forward --------------------------------------------------------------------------

    def forward(self, counts: torch.Tensor, velocity, depth: torch.Tensor | None = None
                ) -> FilterOutput:
        """Runs one epoch for each sample of the batch.

        Args:
            counts: events per pixel in the epoch, ``(B, 1, H, W)``, non-negative, any real
                dtype (``polarity`` already applied).
            velocity: self-velocity ``(B, 2)`` as ``(v_h, v_v)`` in px/s (magnitudes used; no
                NaN; ``±inf`` → the last bin).
            depth: depth in m ``(B, 1, H, W)`` (0 / negative / non-finite = unknown → bin 0),
                or ``None`` for no depth inhibition.

        Returns:
            :class:`FilterOutput` of tensors: ``position (B, 2)`` ``(x, y)`` px (the module's
            dtype), ``found (B,)`` bool, ``row_hist (B, n_row_bins)`` and
            ``col_hist (B, n_col_bins)`` (the module's dtype, integer-valued, differentiable),
            ``s_h``, ``s_v``, ``s3`` ``(B, 1, H, W)`` 0/1 in the module's dtype. When nothing
            survives, ``position`` is bin 0's centre and ``found`` is False.

        Raises:
            ValueError: on wrong shapes (``H``/``W`` differing from ``cfg``, ``velocity`` not
                ``(B, 2)``), negative or non-finite counts, or a NaN velocity.
        """
        cfg = self.cfg
        c = self._check_counts(counts)
        batch = c.shape[0]
        vel = self._check_velocity(velocity, batch)
        dep = self._check_depth(depth, batch)

        # Layer 1: DVS neurons.
        b = c.clamp(max=1) if cfg.binarize else c

        # Layer 2: excitation through the fixed sparse span kernels.
        e_h, e_v = self._excitation(b)

        # Layer 2: inhibition from the velocity thermometer and the per-pixel depth thermometer.
        v_table = self.velocity_table
        v_bins = velocity_bins(vel, cfg)
        u_h = e_h - v_table[v_bins[:, 0]].view(batch, 1, 1, 1)
        u_v = e_v - v_table[v_bins[:, 1]].view(batch, 1, 1, 1)
        if dep is not None:
            i_d = self.depth_table[depth_bins(dep, cfg)]
            u_h = u_h - i_d
            u_v = u_v - i_d

        # Layer 2 spikes: one IF step, S = [U − θ > 0] (exact; see the module docstring).
        theta = self.threshold
        s_h = self.spike(u_h - theta)
        s_v = self.spike(u_v - theta)

        # Layer 3: AND.
        s3 = s_h * s_v

        # Layer 4: binned histograms, first maximum, found.
        row_hist = self._binned(s3.sum(dim=3)[:, 0], cfg.n_row_bins)
        col_hist = self._binned(s3.sum(dim=2)[:, 0], cfg.n_col_bins)
        position = torch.stack([self.col_centers[torch.argmax(col_hist, dim=1)],
                                self.row_centers[torch.argmax(row_hist, dim=1)]], dim=1)
        found = row_hist.sum(dim=1) >= cfg.min_activity
        return FilterOutput(position, found, row_hist, col_hist, s_h, s_v, s3)

    def _excitation(self, b: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``E_h``, ``E_v`` ``(B, 1, H, W)`` of the layer-1 output ``b`` (zero outside the sensor).

        ``"conv"``: ``conv2d`` with the ``(1, s)`` kernel on ``b`` padded ``s − 1`` on the left
        (conv2d is a cross-correlation: tap ``j`` sees pixel ``x + j − (s−1)``, hence the flipped
        ``w_h``) and the ``(s, 1)`` kernel on ``b`` padded ``s − 1`` at the bottom.
        ``"shift"``: the same sparse convolution as ``s`` shifted, weighted adds in tap order
        ``k = 0 … s−1``.
        """
        s = self.cfg.span
        height, width = b.shape[2], b.shape[3]
        w_h, w_v = self.span_weights
        p_h = F.pad(b, (s - 1, 0, 0, 0))
        p_v = F.pad(b, (0, 0, 0, s - 1))
        if self.excitation == "conv":
            e_h = F.conv2d(p_h, w_h.flip(0).view(1, 1, 1, s))
            e_v = F.conv2d(p_v, w_v.view(1, 1, s, 1))
            return e_h, e_v
        e_h = p_h[..., s - 1:] * w_h[0]
        e_v = p_v[..., :height, :] * w_v[0]
        for k in range(1, s):  # addcmul: e + slice·w[k], rounded once (exact for integers)
            e_h = torch.addcmul(e_h, p_h[..., s - 1 - k:s - 1 - k + width], w_h[k])
            e_v = torch.addcmul(e_v, p_v[..., k:k + height, :], w_v[k])
        return e_h, e_v

    def _binned(self, per_pixel: torch.Tensor, n_bins: int) -> torch.Tensor:
        """Sums ``(B, n)`` per-pixel counts into ``n_bins`` bins of ``hist_bin`` px."""
        beta = self.cfg.hist_bin
        n = per_pixel.shape[1]
        padded = F.pad(per_pixel, (0, n_bins * beta - n))
        return padded.view(per_pixel.shape[0], n_bins, beta).sum(dim=2)

    def extra_repr(self) -> str:
        cfg = self.cfg
        return (f"height={cfg.height}, width={cfg.width}, span={cfg.span}, "
                f"learnable={self.learnable}, dtype={self.dtype}")
