"""Algorithm 2: the suspicion-score fusion of SNN outputs with CNN detections.

The fusion runs once per SNN epoch (docs/design.md, "Fusion (Algorithm 2)" and "Time and latency").
Its state is explicit (:class:`FusionState`): the suspicion level, the anchor (the latest CNN
detection's centre, moved along by consistent SNN outputs) and the previous SNN position.
:func:`fusion_step` is the pure function; :class:`FusionTracker` only holds the config and the
state. Every choice the paper leaves open is a :class:`FusionConfig` field.

One step, in this order:

1. **CNN results.** Each CNN result that became available since the previous step (oldest
   first) updates the anchor: a detection sets it to the box centre and records the box area;
   a run that found no drone drops it (``miss_drops_anchor``) and, with
   ``miss_resets_suspicion``, sets the suspicion to zero.
2. **Anchor age.** An anchor older than ``anchor_max_age_us`` (from the frame it came from, or
   from the last SNN output that moved it) is dropped; ``None`` keeps it forever.
3. **Suspicion** (the paper's temporal-consistency check). If the SNN found activity and the
   previous SNN output also did, and they lie within ``snn_radius_px`` of each other, the
   suspicion rises by one (capped at ``suspicion_max``); otherwise it falls by one, not below
   zero. The paper updates it only without a CNN detection; ``suspicion_with_anchor`` (default
   ``True``, as the paper's Fig. 4 shows it staying high in case 3) keeps updating it while an
   anchor is held.
4. **Output.**

   - With an anchor: an SNN output within ``anchor_radius_px`` of it is consistent; the fused
     output is then the SNN position (``consistent_output="snn"``, the paper's text) or the
     anchor (``"anchor"``, the pseudo-code), and with ``anchor_follows_snn`` the anchor moves to
     the SNN position. An inconsistent or missing SNN output is replaced by the anchor
     (``inconsistent_output="anchor"``) or gives no output (``"none"``).
   - Without an anchor: the SNN position is the fused output when the suspicion exceeds
     ``suspicion_threshold`` (strictly) and the SNN found activity this epoch.

   With the SNN-trust check (``trust_window`` > 0, not in the paper), a step in which a fresh
   CNN detection arrived first records whether the SNN output agrees with it (within
   ``anchor_radius_px``); while the SNN is not trusted it is never the output and never moves
   the anchor (see :class:`FusionConfig`).

5. **CNN request.** ``request_cnn`` is true when the suspicion has just crossed the threshold
   (was ≤, now >) and there is no anchor — the on-demand trigger that a scheduler may honour.

Positions are ``(x, y)`` px floats; "within r" means ``dx² + dy² ≤ r²`` (no square root, so the
C++ port compares the same numbers).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Literal, NamedTuple

import numpy as np

SOURCE_NONE = 0
"""Fused output source code: no output."""
SOURCE_SNN = 1
"""Fused output source code: the SNN position."""
SOURCE_ANCHOR = 2
"""Fused output source code: the anchor (the CNN detection, possibly moved along)."""
SOURCE_TRACK = 3
"""Fused output source code: the target tracker's estimate (CNN results only this step)."""
SOURCE_TRACK_EVENT = 4
"""Fused output source code: the target tracker's estimate with this epoch's event readout."""
SOURCE_NAMES = ("none", "snn", "anchor", "track", "track+events")


@dataclass(frozen=True)
class FusionConfig:
    """Settings of Algorithm 2.

    Args:
        snn_radius_px: two consecutive SNN outputs closer than this (px, inclusive) are
            temporally consistent and raise the suspicion.
        anchor_radius_px: an SNN output within this distance (px, inclusive) of the anchor is
            consistent with the CNN. The default is the authors' 122 px (at 640×480), for
            both radii. Measured with ``configs/dse/fusion_videos.yaml`` (8 held-out real drone
            videos, static camera, shipped detector, SNN radius 40 px, 2026-12-17): 122 and
            40 px within 0.2–1.7 points of each other, neither better at every CNN latency
            (docs/results.md). Where the SNN is less accurate
            than the metric's radius, a radius below it is better: on a 3 s simulated
            sparse-forest sequence at 320×240 (default filter: 4 % of SNN outputs within
            50 px) with an exact CNN at 63 ms, fused accuracy 0.97 at 40 px and 0.06 at
            122 px — the chase uses 40.
        suspicion_threshold: the SNN alone becomes the fused output when the suspicion is
            strictly above this (the authors used 6).
        suspicion_max: cap of the suspicion level (``None``: no cap). A cap bounds how long a
            stale high suspicion takes to fall; the default is twice the threshold.
        suspicion_with_anchor: keep updating the suspicion while an anchor is held.
        consistent_output: ``"snn"``: an SNN output consistent with the anchor is the fused
            output (the paper's text); ``"anchor"``: the anchor is (the pseudo-code).
        anchor_follows_snn: a consistent SNN output moves the anchor to its position.
        inconsistent_output: ``"anchor"``: with an anchor, an inconsistent or missing SNN
            output is replaced by the anchor; ``"none"``: no fused output then.
        miss_drops_anchor: a CNN run that finds no drone drops the anchor.
        miss_resets_suspicion: a CNN run that finds no drone also sets the suspicion to zero
            (the paper's Fig. 4D: "CNN detections also verify that the prey is not present …
            This causes the suspicion score to stay at zero"); the SNN must then build it up
            again before it alone is the fused output. Off: a miss leaves the suspicion alone
            (the pseudo-code).
        anchor_max_age_us: drop an anchor not refreshed (by a CNN detection or, with
            ``anchor_follows_snn``, a consistent SNN output) for this long, µs; ``None``: never.
        trust_window: the SNN-trust check (not in the paper; 0: off, Algorithm 2 as
            published). Each step in which a fresh CNN detection arrived checks the SNN: it
            agrees when its output of that step lies within ``anchor_radius_px`` of the
            detection. The last ``trust_window`` checks are kept (at most 32).
        trust_min_agreements: the SNN is trusted while at least this many of the kept checks
            agree. An untrusted SNN still drives the suspicion and the on-demand trigger (so
            the CNN keeps checking it), but is never the fused output and never moves the
            anchor: a consistent SNN output is replaced by the anchor, and without an anchor
            there is no output. The fused stream is then the CNN's, at the SNN's rate.
        trust_unchecked: checks not yet made count as agreeing (``True``: a fresh tracker
            trusts the SNN, which may then steer before any CNN result, the paper's case 1)
            or as disagreeing (``False``: the SNN must first agree with the CNN
            ``trust_min_agreements`` times).

    Raises:
        ValueError: for a non-positive radius, a negative threshold, a cap below the threshold,
            an unknown mode or a non-positive age.
    """

    snn_radius_px: float = 122.0
    anchor_radius_px: float = 122.0
    suspicion_threshold: int = 6
    suspicion_max: int | None = 12
    suspicion_with_anchor: bool = True
    consistent_output: Literal["snn", "anchor"] = "snn"
    anchor_follows_snn: bool = True
    inconsistent_output: Literal["anchor", "none"] = "anchor"
    miss_drops_anchor: bool = True
    miss_resets_suspicion: bool = False
    anchor_max_age_us: int | None = None
    trust_window: int = 0
    trust_min_agreements: int = 0
    trust_unchecked: bool = True

    def __post_init__(self) -> None:
        for name in ("snn_radius_px", "anchor_radius_px"):
            v = getattr(self, name)
            if not (is_real_number(v) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a finite number > 0 px; got {v!r}")
        if not (is_whole_number(self.suspicion_threshold) and self.suspicion_threshold >= 0):
            raise ValueError(f"suspicion_threshold must be an integer ≥ 0; got "
                             f"{self.suspicion_threshold!r}")
        if self.suspicion_max is not None and not (
                is_whole_number(self.suspicion_max)
                and self.suspicion_max > self.suspicion_threshold):
            raise ValueError(f"suspicion_max must be an integer > suspicion_threshold "
                             f"({self.suspicion_threshold}) or None; got {self.suspicion_max!r}")
        if self.consistent_output not in ("snn", "anchor"):
            raise ValueError(f"consistent_output must be 'snn' or 'anchor'; got "
                             f"{self.consistent_output!r}")
        if self.inconsistent_output not in ("anchor", "none"):
            raise ValueError(f"inconsistent_output must be 'anchor' or 'none'; got "
                             f"{self.inconsistent_output!r}")
        if self.anchor_max_age_us is not None and not (
                is_real_number(self.anchor_max_age_us) and self.anchor_max_age_us > 0):
            raise ValueError(f"anchor_max_age_us must be > 0 or None; got "
                             f"{self.anchor_max_age_us!r}")
        if not (is_whole_number(self.trust_window) and 0 <= self.trust_window <= 32):
            raise ValueError(f"trust_window must be an integer in [0, 32] (0: no SNN-trust "
                             f"check); got {self.trust_window!r}")
        if not (is_whole_number(self.trust_min_agreements)
                and 0 <= self.trust_min_agreements <= self.trust_window):
            raise ValueError(f"trust_min_agreements must be an integer in [0, trust_window = "
                             f"{self.trust_window}]; got {self.trust_min_agreements!r}")


def is_real_number(v) -> bool:
    """A real number (Python or numpy), not a bool."""
    return isinstance(v, int | float | np.integer | np.floating) and not isinstance(v, bool)


def is_whole_number(v) -> bool:
    """A finite real number with no fractional part."""
    return is_real_number(v) and math.isfinite(v) and float(v) == int(v)


class CnnResult(NamedTuple):
    """One CNN inference, as the fusion sees it.

    Attributes:
        frame_t_us: capture time of the frame it ran on, µs.
        available_t_us: when the result exists (``frame_t_us`` + latency, or later), µs.
        found: a drone was detected.
        position: the top box's centre ``(x, y)`` px (ignored when not found).
        box: the top box ``(x0, y0, x1, y1)`` px, or ``None``.
        score: the top box's score.
    """

    frame_t_us: int
    available_t_us: int
    found: bool
    position: tuple[float, float] = (0.0, 0.0)
    box: tuple[float, float, float, float] | None = None
    score: float = 0.0

    @property
    def box_area_px2(self) -> float:
        """The box area in px² (0 without a box)."""
        if self.box is None:
            return 0.0
        x0, y0, x1, y1 = self.box
        return float(max(0.0, x1 - x0) * max(0.0, y1 - y0))


@dataclass(frozen=True)
class FusionState:
    """The fusion's state between epochs.

    Attributes:
        suspicion: the suspicion level (≥ 0).
        anchor: the anchor position ``(x, y)`` px, or ``None``.
        anchor_t_us: when the anchor was last refreshed, µs.
        anchor_area_px2: the box area of the CNN detection that set the anchor, px² (0 when
            there is no anchor or the detection had no box).
        prev_snn: the previous epoch's SNN position when it found activity, else ``None``.
        trust_checks: the SNN-trust checks made so far, capped at the config's
            ``trust_window``.
        trust_agreements: the kept checks' outcomes, a bit mask, newest in bit 0 (1: the SNN
            agreed with the CNN detection).
    """

    suspicion: int = 0
    anchor: tuple[float, float] | None = None
    anchor_t_us: int = 0
    anchor_area_px2: float = 0.0
    prev_snn: tuple[float, float] | None = None
    trust_checks: int = 0
    trust_agreements: int = 0

    def snn_trusted(self, config: FusionConfig) -> bool:
        """Whether the SNN is trusted under ``config`` (:func:`snn_trusted`)."""
        return snn_trusted(self.trust_checks, self.trust_agreements, config)


def snn_trusted(trust_checks: int, trust_agreements: int, config: FusionConfig) -> bool:
    """Whether the SNN is trusted after ``trust_checks`` checks with outcomes
    ``trust_agreements`` (see :class:`FusionState`); always with ``trust_window`` 0."""
    if config.trust_window == 0:
        return True
    agreeing = bin(trust_agreements).count("1")
    if config.trust_unchecked:
        agreeing += config.trust_window - trust_checks
    return agreeing >= config.trust_min_agreements


class FusedOutput(NamedTuple):
    """One step's fused output.

    Attributes:
        found: the fused output claims the target.
        position: ``(x, y)`` px (``(nan, nan)`` when not found).
        source: :data:`SOURCE_NONE`, :data:`SOURCE_SNN` or :data:`SOURCE_ANCHOR`.
        suspicion: the suspicion after the step.
        request_cnn: the on-demand trigger (see the module notes).
        snn_consistent: the SNN output agreed with the anchor (False without an anchor).
        data_t_us: when the data the output shows was taken, µs: the anchor's time for an
            anchor output (before this step's SNN output moves it), else the SNN output's
            (``fusion_step``'s ``data_t_us``).
    """

    found: bool
    position: tuple[float, float]
    source: int
    suspicion: int
    request_cnn: bool
    snn_consistent: bool
    data_t_us: int = 0
    snn_trusted: bool = True


def within(a: tuple[float, float], b: tuple[float, float], radius_px: float) -> bool:
    """Whether two positions lie within ``radius_px`` (inclusive, compared squared)."""
    dx = float(a[0]) - float(b[0])
    dy = float(a[1]) - float(b[1])
    return dx * dx + dy * dy <= float(radius_px) * float(radius_px)


def apply_cnn_result(state: FusionState, result: CnnResult, config: FusionConfig) -> FusionState:
    """Updates the anchor with one CNN result (step 1 of the module notes)."""
    if result.found:
        return replace(state, anchor=(float(result.position[0]), float(result.position[1])),
                       anchor_t_us=int(result.frame_t_us), anchor_area_px2=result.box_area_px2)
    if config.miss_resets_suspicion:
        state = replace(state, suspicion=0)
    if config.miss_drops_anchor:
        return replace(state, anchor=None, anchor_area_px2=0.0)
    return state


def fusion_step(
    state: FusionState,
    snn_found: bool,
    snn_position: tuple[float, float],
    t_us: int,
    config: FusionConfig,
    cnn_results: tuple[CnnResult, ...] | list[CnnResult] = (),
    data_t_us: int | None = None,
) -> tuple[FusionState, FusedOutput]:
    """One epoch of Algorithm 2 (see the module notes for the exact order).

    Args:
        state: the state after the previous epoch.
        snn_found: the SNN found activity this epoch.
        snn_position: the SNN position ``(x, y)`` px (ignored when not found).
        t_us: the step's time (the SNN output's availability), µs.
        config: the settings.
        cnn_results: CNN results that became available since the previous step, oldest first.
        data_t_us: when the SNN output's data ends (its epoch end), µs: the time an anchor
            that follows the SNN output carries (``anchor_t_us``); ``None``: ``t_us``.

    Raises:
        ValueError: when a found SNN position is not finite.

    Returns:
        ``(new_state, output)``.
    """
    for result in cnn_results:
        state = apply_cnn_result(state, result, config)
    anchor = state.anchor
    if anchor is not None and config.anchor_max_age_us is not None and \
            t_us - state.anchor_t_us > config.anchor_max_age_us:
        state = replace(state, anchor=None, anchor_area_px2=0.0)
        anchor = None
    snn = (float(snn_position[0]), float(snn_position[1])) if snn_found else None
    if snn is not None and not (math.isfinite(snn[0]) and math.isfinite(snn[1])):
        raise ValueError(f"the SNN found the target at a non-finite position {snn_position!r}")

    suspicion = state.suspicion
    if anchor is None or config.suspicion_with_anchor:
        if snn is not None and state.prev_snn is not None and \
                within(snn, state.prev_snn, config.snn_radius_px):
            suspicion += 1
            if config.suspicion_max is not None:
                suspicion = min(suspicion, int(config.suspicion_max))
        else:
            suspicion = max(0, suspicion - 1)
    threshold = int(config.suspicion_threshold)
    request = anchor is None and state.suspicion <= threshold < suspicion

    anchor_t = shown_t = state.anchor_t_us
    snn_t = int(t_us if data_t_us is None else data_t_us)
    nan = (float("nan"), float("nan"))
    consistent = anchor is not None and snn is not None and \
        within(snn, anchor, config.anchor_radius_px)
    checks, agreements = state.trust_checks, state.trust_agreements
    window = int(config.trust_window)
    if window and anchor is not None and cnn_results and cnn_results[-1].found:
        agreements = ((agreements << 1) | int(consistent)) & ((1 << window) - 1)
        checks = min(checks + 1, window)
    trusted = snn_trusted(checks, agreements, config)
    if anchor is not None:
        if consistent and trusted:
            shows_snn = config.consistent_output == "snn"
            out = FusedOutput(True, snn if shows_snn else anchor,
                              SOURCE_SNN if shows_snn else SOURCE_ANCHOR,
                              suspicion, request, True, snn_t if shows_snn else shown_t, True)
            if config.anchor_follows_snn:
                anchor, anchor_t = snn, snn_t
        elif consistent or config.inconsistent_output == "anchor":
            out = FusedOutput(True, anchor, SOURCE_ANCHOR, suspicion, request, consistent,
                              shown_t, trusted)
        else:
            out = FusedOutput(False, nan, SOURCE_NONE, suspicion, request, False, snn_t, trusted)
    elif snn is not None and suspicion > threshold and trusted:
        out = FusedOutput(True, snn, SOURCE_SNN, suspicion, request, False, snn_t, True)
    else:
        out = FusedOutput(False, nan, SOURCE_NONE, suspicion, request, False, snn_t, trusted)
    new_state = FusionState(suspicion=suspicion, anchor=anchor, anchor_t_us=anchor_t,
                            anchor_area_px2=state.anchor_area_px2, prev_snn=snn,
                            trust_checks=checks, trust_agreements=agreements)
    return new_state, out


@dataclass
class FusionTracker:
    """Algorithm 2 with its state: call :meth:`step` once per SNN epoch.

    Args:
        config: the settings.
        state: the initial state (default: suspicion 0, no anchor).

    Example:
        >>> tracker = FusionTracker(FusionConfig(suspicion_threshold=1))
        >>> tracker.step(True, (10.0, 10.0), 0).found
        False
        >>> tracker.step(True, (12.0, 11.0), 1).suspicion
        1
    """

    config: FusionConfig = field(default_factory=FusionConfig)
    state: FusionState = field(default_factory=FusionState)

    def reset(self) -> None:
        """Back to suspicion 0, no anchor, no previous SNN output."""
        self.state = FusionState()

    def step(self, snn_found: bool, snn_position: tuple[float, float], t_us: int,
             cnn_results: tuple[CnnResult, ...] | list[CnnResult] = (),
             data_t_us: int | None = None) -> FusedOutput:
        """Runs :func:`fusion_step` and keeps the new state; returns the output."""
        self.state, out = fusion_step(self.state, snn_found, snn_position, t_us, self.config,
                                      cnn_results, data_t_us)
        return out


__all__ = ["SOURCE_ANCHOR", "SOURCE_NAMES", "SOURCE_NONE", "SOURCE_SNN", "SOURCE_TRACK",
           "SOURCE_TRACK_EVENT", "CnnResult",
           "FusedOutput", "FusionConfig", "FusionState", "FusionTracker", "apply_cnn_result",
           "fusion_step", "snn_trusted", "within"]
