"""Picklable surrogate-gradient spike functions for the ego-motion filter's layer-2 neurons.

snntorch's surrogate factories (``snntorch.surrogate.fast_sigmoid()``, ``atan()``, …) return
closures (``fast_sigmoid.<locals>.inner``) that cannot be pickled, and every snntorch neuron
(``snntorch.Leaky``, ``snntorch.Lapicque``, …) stores such a closure — its default
``spike_grad`` is ``atan()`` — so a module holding one cannot go through ``torch.save`` /
``pickle``. snntorch's ``torch.autograd.Function`` classes themselves (``FastSigmoid``, ``ATan``,
``StraightThroughEstimator``) are top-level and picklable; :class:`SurrogateSpike` is
a small top-level ``nn.Module`` that holds only the surrogate's name and slope and calls the
snntorch class, so it pickles and round-trips through ``state_dict`` trivially (it has no
tensors).

Forward pass: the Heaviside step ``S = 1 if U > 0 else 0`` — **strict**, exactly snntorch's
``(input_ > 0).float()`` (an input of exactly 0 does not spike), returned in the input's dtype.
Backward pass: the chosen surrogate's derivative. snntorch's ``Sigmoid`` is not offered: its
backward computes ``exp(−kU) / (exp(−kU) + 1)²``, which is ``inf / inf = NaN`` once
``kU < −709`` — and the filter's depth inhibition (up to 600 events by default) gets there.
"""

from __future__ import annotations

import torch
from snntorch import surrogate as _snn_surrogate
from torch import nn

SURROGATES = ("fast_sigmoid", "atan", "straight_through")
"""Names accepted by :class:`SurrogateSpike`."""


class SurrogateSpike(nn.Module):
    """Heaviside spike with a surrogate gradient, picklable.

    ``forward(u)`` returns ``float(u > 0)`` (strict, in ``u``'s dtype); the backward pass uses
    snntorch's surrogate derivative:

    - ``"fast_sigmoid"``: ``∂S/∂U = 1 / (1 + k|U|)²`` (SuperSpike; ``snntorch.surrogate.
      FastSigmoid``), ``k = slope``;
    - ``"atan"``: ``∂S/∂U = (α/2) / (1 + (π α U / 2)²)`` (``snntorch.surrogate.ATan``),
      ``α = slope``;
    - ``"straight_through"``: ``∂S/∂U = 1`` (``snntorch.surrogate.StraightThroughEstimator``;
      ``slope`` unused).

    Args:
        kind: one of :data:`SURROGATES`.
        slope: the surrogate's sharpness (> 0), in 1 / (membrane unit). The ego-motion filter's
            membrane is counted in events, so a slope near 1 keeps a neuron a few events away
            from threshold learnable.

    Raises:
        ValueError: on an unknown ``kind`` or a non-positive ``slope``.
    """

    def __init__(self, kind: str = "fast_sigmoid", slope: float = 1.0):
        super().__init__()
        if kind not in SURROGATES:
            raise ValueError(f"surrogate kind must be one of {SURROGATES}; got {kind!r}")
        slope = float(slope)
        if not slope > 0 or slope == float("inf"):
            raise ValueError(f"surrogate slope must be a finite number > 0; got {slope!r}")
        self.kind = kind
        self.slope = slope

    def forward(self, u: torch.Tensor) -> torch.Tensor:
        """Spikes of the shifted membrane ``u = U − θ``.

        Args:
            u: any shape, floating dtype.

        Returns:
            0/1 tensor of ``u``'s shape and dtype (1 where ``u > 0``).
        """
        if self.kind == "fast_sigmoid":
            spk = _snn_surrogate.FastSigmoid.apply(u, self.slope)
        elif self.kind == "atan":
            spk = _snn_surrogate.ATan.apply(u, self.slope)
        else:
            spk = _snn_surrogate.StraightThroughEstimator.apply(u)
        return spk.to(u.dtype)

    def extra_repr(self) -> str:
        return f"kind={self.kind!r}, slope={self.slope}"
