"""Running a detector on frames: the top drone box per frame, the shipped default, latency.

The shipped default detector is ``spikefuse/detect/checkpoints/fcos_tiny_default.pt`` (a
:func:`~spikefuse.detect.save_detector` file, trained by ``configs/detector/default.yaml``)
with its second stage ``verifier_default.pt`` (a :class:`~spikefuse.detect.verify.VerifierEnsemble`
of two :class:`~spikefuse.detect.verify.BoxVerifier` trained on that detector's boxes by
``train/train_verifier.py``, each crop scored as it is and mirrored); :func:`default_checkpoint`
finds the detector and says how to make one when it is missing, :func:`resolve_verifier`
decides which verifier goes with a detector.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import torch
from torch import nn

from spikefuse.detect.verify import DETECTOR_SCORE_WEIGHT, load_verifier, verify_output
from spikefuse.detect.zoo import DRONE_LABEL, load_detector
from spikefuse.fusion.timeline import Detection

DEFAULT_CHECKPOINT = Path(__file__).resolve().parent / "checkpoints" / "fcos_tiny_default.pt"
"""Where the shipped default detector lives (inside the package)."""

TRAIN_COMMAND = "python train/train.py fit --config configs/detector/default.yaml"
"""The command that trains the default detector (see the config's header for the data)."""

DEFAULT_VERIFIER = DEFAULT_CHECKPOINT.parent / "verifier_default.pt"
"""The shipped detector's second stage (mined on its boxes)."""

DEFAULT_SCORE_THRESHOLD = 0.5
"""A frame has a drone iff its top drone score is at least this (:class:`FrameDetector`)."""


def check_score_threshold(value: float, name: str = "score_threshold") -> float:
    """``value`` as a score threshold (finite, in [0, 1]).

    Raises:
        ValueError: naming ``name`` (e.g. the command-line flag) otherwise.
    """
    if not (np.isfinite(value) and 0.0 <= value <= 1.0):
        raise ValueError(f"{name} must be in [0, 1]; got {value!r}")
    return float(value)

VERIFIER_COMMAND = ("python train/train_verifier.py --out runs/verifier2 && "
                    "python train/train_verifier.py --out runs/verifier3 --background-copies 2 && "
                    "python train/ensemble_verifiers.py runs/verifier2/verifier.pt "
                    "runs/verifier3/verifier.pt --flip "
                    "--save spikefuse/detect/checkpoints/verifier_default.pt")
"""The commands that train the default verifier's two members and combine them."""


def default_checkpoint() -> Path:
    """The shipped default detector's file.

    Raises:
        ValueError: when it is missing, saying how to train one.
    """
    if DEFAULT_CHECKPOINT.is_file():
        return DEFAULT_CHECKPOINT
    raise ValueError(f"the default detector checkpoint {DEFAULT_CHECKPOINT} is missing; train "
                     f"one with\n  {TRAIN_COMMAND}\nand pass it with --detector/--checkpoint")


def resolve_verifier(verifier: str | Path | None, detector: str | Path | None) -> Path | None:
    """The verifier file to use with a detector.

    Args:
        verifier: ``"auto"`` (the shipped verifier with the shipped detector, none with
            another: a verifier is trained on one detector's boxes), ``"none"`` / ``None``
            (none), or a verifier file.
        detector: the detector's checkpoint (``None``: the shipped one).

    Returns:
        The file, or ``None``.

    Raises:
        ValueError: when the file is missing (for ``"auto"``: the shipped one, saying how to
            train it).
    """
    if verifier is None or str(verifier) == "none":
        return None
    if str(verifier) == "auto":
        shipped = detector is None or Path(detector).resolve() == DEFAULT_CHECKPOINT.resolve()
        if not shipped:
            return None
        if not DEFAULT_VERIFIER.is_file():
            raise ValueError(f"the default verifier {DEFAULT_VERIFIER} is missing; train it "
                             f"with\n  {VERIFIER_COMMAND}\nor pass --verifier none")
        return DEFAULT_VERIFIER
    path = Path(verifier)
    if not path.is_file():
        raise ValueError(f"verifier file {path} does not exist")
    return path


def best_drone_box(output: dict) -> tuple[float, tuple[float, float, float, float] | None]:
    """The top-scoring drone detection of one image's output.

    Args:
        output: a torchvision detection output (``boxes`` x1, y1, x2, y2 px; ``scores``;
            ``labels``).

    Returns:
        ``(score, (x0, y0, x1, y1))`` of the best box with label 1, or ``(nan, None)`` when
        there is none.
    """
    keep = output["labels"] == DRONE_LABEL
    if not bool(keep.any()):
        return float("nan"), None
    scores = output["scores"][keep]
    k = int(torch.argmax(scores))
    x0, y0, x1, y1 = (float(v) for v in output["boxes"][keep][k])
    return float(scores[k]), (x0, y0, x1, y1)


def rgb_to_tensor(rgb: np.ndarray) -> torch.Tensor:
    """uint8 ``(H, W, 3)`` RGB → float ``(3, H, W)`` in ``[0, 1]``.

    Raises:
        ValueError: for another shape or dtype.
    """
    a = np.asarray(rgb)
    if a.ndim != 3 or a.shape[2] != 3 or a.dtype != np.uint8:
        raise ValueError(f"a frame must be uint8 (H, W, 3) RGB; got {a.dtype} {a.shape}")
    return torch.from_numpy(np.ascontiguousarray(a)).permute(2, 0, 1).float().div_(255.0)


class FrameDetector:
    """A detector as the fusion uses it: RGB frame in, :class:`Detection` out.

    Args:
        model: a zoo detector (``nn.Module``); put in evaluation mode.
        score_threshold: a frame has a drone iff its top drone score is ≥ this.
        threads: torch intra-op threads while detecting (``None``: leave as is).
        verifier: a second stage (:class:`~spikefuse.detect.verify.BoxVerifier` or
            :class:`~spikefuse.detect.verify.VerifierEnsemble`): the box is
            then the best of the top ``top_k`` drone boxes by ``score^w · verifier
            probability^(1−w)``, and that is the score the threshold applies to
            (:func:`~spikefuse.detect.verify.verify_output`).
        top_k: the verifier's candidates per frame.
        detector_weight: ``w`` (default
            :data:`~spikefuse.detect.verify.DETECTOR_SCORE_WEIGHT`).
    """

    def __init__(self, model: nn.Module, score_threshold: float = DEFAULT_SCORE_THRESHOLD,
                 threads: int | None = None, verifier: nn.Module | None = None,
                 top_k: int = 5, detector_weight: float = DETECTOR_SCORE_WEIGHT) -> None:
        score_threshold = check_score_threshold(score_threshold)
        if threads is not None and int(threads) < 1:
            raise ValueError(f"threads must be ≥ 1; got {threads!r}")
        if int(top_k) < 1:
            raise ValueError(f"top_k must be ≥ 1; got {top_k!r}")
        self.model = model.eval()
        self.score_threshold = score_threshold
        self.threads = threads
        self.verifier = None if verifier is None else verifier.eval()
        self.top_k = int(top_k)
        if not (np.isfinite(detector_weight) and 0.0 <= detector_weight <= 1.0):
            raise ValueError(f"detector_weight must be in [0, 1]; got {detector_weight!r}")
        self.detector_weight = float(detector_weight)

    @classmethod
    def from_checkpoint(cls, path: str | Path | None = None,
                        score_threshold: float = DEFAULT_SCORE_THRESHOLD,
                        threads: int | None = None, verifier: str | Path | None = "auto",
                        top_k: int = 5) -> FrameDetector:
        """Loads a checkpoint (``None``: the shipped default) and its verifier
        (:func:`resolve_verifier`: by default the shipped one with the shipped detector),
        safely (``weights_only``)."""
        vpath = resolve_verifier(verifier, path)
        return cls(load_detector(None, default_checkpoint() if path is None else path),
                   score_threshold, threads,
                   None if vpath is None else load_verifier(vpath), top_k)

    def __call__(self, rgb: np.ndarray) -> Detection:
        """Detects on one uint8 ``(H, W, 3)`` RGB frame."""
        old = torch.get_num_threads()
        if self.threads is not None:
            torch.set_num_threads(int(self.threads))
        try:
            with torch.inference_mode():
                image = rgb_to_tensor(rgb)
                out = self.model([image])[0]
                if self.verifier is not None:
                    out = verify_output(out, image, self.verifier, self.top_k,
                                        detector_weight=self.detector_weight)
        finally:
            if self.threads is not None:
                torch.set_num_threads(old)
        score, box = best_drone_box(out)
        found = box is not None and score >= self.score_threshold
        return Detection(bool(found), box, 0.0 if np.isnan(score) else score)

    def measure_latency_ms(self, size: tuple[int, int], repeats: int = 5,
                           warmup: int = 1) -> float:
        """Median wall-clock latency (ms) of one frame of ``size = (W, H)`` on this host."""
        if repeats < 1:
            raise ValueError("repeats must be ≥ 1")
        rgb = np.random.default_rng(0).integers(0, 256, (size[1], size[0], 3), dtype=np.uint8)
        for _ in range(warmup):
            self(rgb)
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            self(rgb)
            times.append((time.perf_counter() - t0) * 1e3)
        return float(np.median(times))


__all__ = ["DEFAULT_CHECKPOINT", "DEFAULT_SCORE_THRESHOLD", "DEFAULT_VERIFIER", "DRONE_LABEL",
           "TRAIN_COMMAND", "VERIFIER_COMMAND", "FrameDetector", "best_drone_box",
           "check_score_threshold", "default_checkpoint", "resolve_verifier", "rgb_to_tensor"]
