"""The detector zoo: torchvision detection models built without downloading any weights.

Every model is a plain :class:`torch.nn.Module` of a torchvision detection class (Faster R-CNN,
RetinaNet, FCOS, SSD) with ``num_classes`` outputs, class 0 being the background and class 1 the
drone (:data:`DRONE_LABEL`); a detector trained with the distractor classes has
``len(DETECTION_CLASSES)`` classes, 2–4 being the airplane, bird and helicopter that a drone
detector must not call a drone (:data:`DETECTION_CLASSES`). Weights are never downloaded: the
builders are called with ``weights=None, weights_backbone=None``, so a model starts from
torchvision's random initialisation until a local checkpoint is loaded (:func:`load_detector`).

Models (:data:`DETECTOR_NAMES`):

- ``fasterrcnn_resnet50_fpn``, ``fasterrcnn_mobilenet_v3_large_fpn``,
  ``fasterrcnn_mobilenet_v3_large_320_fpn``, ``retinanet_resnet50_fpn``, ``fcos_resnet50_fpn``,
  ``ssdlite320_mobilenet_v3_large``: torchvision's builders.
- ``fasterrcnn_googlenet``, ``fasterrcnn_squeezenet1_1``: Faster R-CNN on the convolutional
  features of torchvision's ``googlenet`` (stride 32, 1024 channels) and ``squeezenet1_1``
  (stride 16, 512 channels), one feature map, an :class:`AnchorGenerator` with 5 sizes × 3
  aspect ratios and a 7×7 :class:`MultiScaleRoIAlign` — torchvision's custom-backbone recipe.
- ``fcos_tiny``: this project's small, fast model for small targets at full resolution: FCOS on a
  shallow backbone (:class:`TinyBackbone`) with two feature maps at strides 8 and 16 and 64
  channels, about 0.4 M parameters. With the default ``min_size=512, max_size=640`` a 640×512
  frame goes in unscaled; each stride-8 location covers 8 px, so targets from about 8 px wide up
  are seen (the distant drones of the real videos are 16–26 px).

Image size: Faster R-CNN, RetinaNet and FCOS resize every image so its short side is
``min_size`` (long side at most ``max_size``); pass ``min_size``/``max_size`` to change it (e.g.
small sizes in tests). SSDlite has a fixed square input: ``min_size`` sets its side (default 320)
and ``max_size`` is ignored.
"""

from __future__ import annotations

import inspect
import io
from collections import OrderedDict
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch
import torchvision
from torch import nn
from torchvision.models import detection
from torchvision.models.detection.anchor_utils import AnchorGenerator
from torchvision.ops import MultiScaleRoIAlign

DRONE_LABEL = 1
"""The class index of a drone in every zoo detector (0 is the background)."""

DETECTION_CLASSES = ("background", "drone", "airplane", "bird", "helicopter")
"""Class names by index for a detector trained with the distractor classes (the classes of the
drone-videos layout); a plain drone detector uses the first two."""

CHECKPOINT_FORMAT = "spikefuse-detector-v1"
"""The ``format`` entry of a checkpoint written by :func:`save_detector`."""


class _FeatureBackbone(nn.Module):
    """Wraps a feature extractor returning one tensor as a single-map detection backbone."""

    def __init__(self, body: nn.Module, out_channels: int) -> None:
        super().__init__()
        self.body = body
        self.out_channels = out_channels

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.body(x)


def _conv_bn(c_in: int, c_out: int, stride: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(c_in, c_out, 3, stride=stride, padding=1, bias=False),
        nn.BatchNorm2d(c_out),
        nn.ReLU(inplace=True),
    )


class TinyBackbone(nn.Module):
    """A shallow CNN with two outputs, at strides 8 (``"0"``) and 16 (``"1"``).

    Four stride-2 stages (16, 32, 64, 96 channels, two 3×3 conv-BN-ReLU each), then 1×1 lateral
    convolutions to ``out_channels`` and a top-down sum (a two-level FPN), so the stride-8 map
    also sees the stride-16 context.

    Args:
        out_channels: channels of both output maps.
        widths: channels of the four stages.
    """

    def __init__(self, out_channels: int = 64, widths: tuple[int, ...] = (16, 32, 64, 96)) -> None:
        super().__init__()
        if len(widths) != 4 or any(int(w) < 1 for w in widths):
            raise ValueError(f"widths must be 4 positive channel counts; got {widths!r}")
        w1, w2, w3, w4 = (int(w) for w in widths)
        self.stage1 = nn.Sequential(_conv_bn(3, w1, 2), _conv_bn(w1, w1, 1))  # /2
        self.stage2 = nn.Sequential(_conv_bn(w1, w2, 2), _conv_bn(w2, w2, 1))  # /4
        self.stage3 = nn.Sequential(_conv_bn(w2, w3, 2), _conv_bn(w3, w3, 1))  # /8
        self.stage4 = nn.Sequential(_conv_bn(w3, w4, 2), _conv_bn(w4, w4, 1))  # /16
        self.lateral8 = nn.Conv2d(w3, out_channels, 1)
        self.lateral16 = nn.Conv2d(w4, out_channels, 1)
        self.smooth8 = nn.Conv2d(out_channels, out_channels, 3, padding=1)
        self.out_channels = out_channels

    def forward(self, x: torch.Tensor) -> OrderedDict[str, torch.Tensor]:
        c8 = self.stage3(self.stage2(self.stage1(x)))
        c16 = self.stage4(c8)
        p16 = self.lateral16(c16)
        up = nn.functional.interpolate(p16, size=c8.shape[-2:], mode="nearest")
        p8 = self.smooth8(self.lateral8(c8) + up)
        return OrderedDict([("0", p8), ("1", p16)])


def _single_map_faster_rcnn(
    backbone: nn.Module, num_classes: int, **kwargs: Any
) -> detection.FasterRCNN:
    anchor_generator = AnchorGenerator(
        sizes=((32, 64, 128, 256, 512),), aspect_ratios=((0.5, 1.0, 2.0),)
    )
    roi_pooler = MultiScaleRoIAlign(featmap_names=["0"], output_size=7, sampling_ratio=2)
    return detection.FasterRCNN(
        backbone,
        num_classes=num_classes,
        rpn_anchor_generator=anchor_generator,
        box_roi_pool=roi_pooler,
        **kwargs,
    )


def _googlenet_features() -> nn.Module:
    net = torchvision.models.googlenet(weights=None, aux_logits=False, init_weights=True)
    names = ("conv1", "maxpool1", "conv2", "conv3", "maxpool2", "inception3a", "inception3b",
             "maxpool3", "inception4a", "inception4b", "inception4c", "inception4d",
             "inception4e", "maxpool4", "inception5a", "inception5b")
    return _FeatureBackbone(nn.Sequential(OrderedDict((n, getattr(net, n)) for n in names)), 1024)


def _build_fasterrcnn_googlenet(num_classes: int, **kwargs: Any) -> nn.Module:
    return _single_map_faster_rcnn(_googlenet_features(), num_classes, **kwargs)


def _build_fasterrcnn_squeezenet(num_classes: int, **kwargs: Any) -> nn.Module:
    features = torchvision.models.squeezenet1_1(weights=None).features
    return _single_map_faster_rcnn(_FeatureBackbone(features, 512), num_classes, **kwargs)


def _build_fcos_tiny(
    num_classes: int, *, out_channels: int = 64, widths: tuple[int, ...] = (16, 32, 64, 96),
    **kwargs: Any,
) -> nn.Module:
    backbone = TinyBackbone(out_channels=out_channels, widths=tuple(widths))
    # FCOS reads the anchor size as the level's stride: regression ranges [0, 64) px at
    # stride 8 and [64, inf) at stride 16; one anchor per location.
    anchor_generator = AnchorGenerator(sizes=((8,), (16,)), aspect_ratios=((1.0,), (1.0,)))
    kwargs.setdefault("min_size", 512)
    kwargs.setdefault("max_size", 640)
    kwargs.setdefault("score_thresh", 0.05)
    kwargs.setdefault("detections_per_img", 20)
    kwargs.setdefault("topk_candidates", 200)
    return detection.FCOS(backbone, num_classes, anchor_generator=anchor_generator, **kwargs)


def _tv(builder: Callable[..., nn.Module]) -> Callable[..., nn.Module]:
    def build(num_classes: int, **kwargs: Any) -> nn.Module:
        return builder(weights=None, weights_backbone=None, num_classes=num_classes, **kwargs)

    build.__doc__ = f"torchvision's ``{builder.__name__}`` without weights."
    return build


def _build_ssdlite(num_classes: int, **kwargs: Any) -> nn.Module:
    size = kwargs.pop("min_size", None)
    kwargs.pop("max_size", None)
    model = detection.ssdlite320_mobilenet_v3_large(
        weights=None, weights_backbone=None, num_classes=num_classes, **kwargs
    )
    if size is not None:
        size = int(size)
        model.transform.min_size = (size,)
        model.transform.max_size = size
        model.transform.fixed_size = (size, size)
        model.size = (size, size)
    return model


_BUILDERS: dict[str, Callable[..., nn.Module]] = {
    "fasterrcnn_resnet50_fpn": _tv(detection.fasterrcnn_resnet50_fpn),
    "fasterrcnn_mobilenet_v3_large_fpn": _tv(detection.fasterrcnn_mobilenet_v3_large_fpn),
    "fasterrcnn_mobilenet_v3_large_320_fpn": _tv(detection.fasterrcnn_mobilenet_v3_large_320_fpn),
    "fasterrcnn_googlenet": _build_fasterrcnn_googlenet,
    "fasterrcnn_squeezenet1_1": _build_fasterrcnn_squeezenet,
    "retinanet_resnet50_fpn": _tv(detection.retinanet_resnet50_fpn),
    "fcos_resnet50_fpn": _tv(detection.fcos_resnet50_fpn),
    "ssdlite320_mobilenet_v3_large": _build_ssdlite,
    "fcos_tiny": _build_fcos_tiny,
}

_CLASSES: dict[str, type[nn.Module]] = {
    "fasterrcnn_resnet50_fpn": detection.FasterRCNN,
    "fasterrcnn_mobilenet_v3_large_fpn": detection.FasterRCNN,
    "fasterrcnn_mobilenet_v3_large_320_fpn": detection.FasterRCNN,
    "fasterrcnn_googlenet": detection.FasterRCNN,
    "fasterrcnn_squeezenet1_1": detection.FasterRCNN,
    "retinanet_resnet50_fpn": detection.RetinaNet,
    "fcos_resnet50_fpn": detection.FCOS,
    "ssdlite320_mobilenet_v3_large": detection.ssd.SSD,
    "fcos_tiny": detection.FCOS,
}
_EXTRA_KWARGS: dict[str, set[str]] = {
    "fasterrcnn_resnet50_fpn": {"trainable_backbone_layers"},
    "fasterrcnn_mobilenet_v3_large_fpn": {"trainable_backbone_layers"},
    "fasterrcnn_mobilenet_v3_large_320_fpn": {"trainable_backbone_layers"},
    "retinanet_resnet50_fpn": {"trainable_backbone_layers"},
    "fcos_resnet50_fpn": {"trainable_backbone_layers"},
    "ssdlite320_mobilenet_v3_large": {"trainable_backbone_layers", "norm_layer", "min_size",
                                      "max_size"},
    "fcos_tiny": {"out_channels", "widths"},
}
_FIXED = {"self", "kwargs", "backbone", "num_classes", "anchor_generator", "rpn_anchor_generator",
          "box_roi_pool", "size", "head"}


def _allowed_kwargs(name: str) -> set[str]:
    params = set(inspect.signature(_CLASSES[name].__init__).parameters) - _FIXED
    return params | _EXTRA_KWARGS.get(name, set())


DETECTOR_NAMES: tuple[str, ...] = tuple(_BUILDERS)
"""The names :func:`build_detector` knows, in the zoo's order."""


def _check_name(name: str) -> str:
    if name not in _BUILDERS:
        raise ValueError(f"unknown detector {name!r}; known: {', '.join(DETECTOR_NAMES)}")
    return name


def build_detector(name: str, num_classes: int = 2, **kwargs: Any) -> nn.Module:
    """Builds a zoo detector with random weights (nothing is downloaded).

    Args:
        name: one of :data:`DETECTOR_NAMES`.
        num_classes: classes including the background (2: background, drone).
        **kwargs: passed to the model class (e.g. ``min_size``, ``max_size``, ``score_thresh``,
            ``box_score_thresh``, ``detections_per_img``); for ``fcos_tiny`` also
            ``out_channels`` and ``widths`` of :class:`TinyBackbone`. ``weights`` and
            ``weights_backbone`` are refused: load local weights with :func:`load_detector`.

    Returns:
        The model, in training mode. RetinaNet, FCOS and SSD score every class index with a
        sigmoid, so their detections may carry label 0 (never trained as positive, so with low
        scores); keep ``labels == 1`` for drones.

    Raises:
        ValueError: for an unknown name, ``num_classes < 2``, a weights argument, or keyword
            arguments the model does not take.
    """
    _check_name(name)
    if isinstance(num_classes, bool) or int(num_classes) != num_classes or num_classes < 2:
        raise ValueError(f"num_classes must be an integer ≥ 2 (background + drone); got "
                         f"{num_classes!r}")
    for key in ("weights", "weights_backbone"):
        if key in kwargs:
            raise ValueError(f"build_detector never downloads weights: drop {key!r} and load a "
                             "local checkpoint with load_detector")
    unknown = sorted(set(kwargs) - _allowed_kwargs(name))
    if unknown:
        raise ValueError(f"detector {name!r} takes no keyword argument(s) {unknown}; it takes "
                         f"{sorted(_allowed_kwargs(name))}")
    try:
        return _BUILDERS[name](int(num_classes), **kwargs)
    except TypeError as exc:
        raise ValueError(f"detector {name!r}: bad keyword arguments {sorted(kwargs)}: {exc}"
                         ) from exc


def save_detector(
    model: nn.Module, path: str | Path, name: str, num_classes: int = 2, **kwargs: Any
) -> Path:
    """Saves a detector's weights with what is needed to rebuild it.

    The file is a plain dict (``format``, ``name``, ``num_classes``, ``kwargs``,
    ``state_dict``) readable with ``torch.load(..., weights_only=True)``.

    Args:
        model: the detector.
        path: the ``.pt`` file to write.
        name: its zoo name.
        num_classes: its number of classes.
        **kwargs: the :func:`build_detector` keyword arguments it was built with (plain
            Python values: numbers, strings, tuples, lists).

    Returns:
        The path written.
    """
    _check_name(name)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().cpu().clone() for k, v in model.state_dict().items()}
    torch.save({"format": CHECKPOINT_FORMAT, "name": name, "num_classes": int(num_classes),
                "kwargs": dict(kwargs), "state_dict": state}, path)
    return path


def _extract_state_dict(obj: Any, path: Path) -> tuple[dict[str, torch.Tensor], dict]:
    """The model state dict in a checkpoint, and the build settings found with it."""
    if not isinstance(obj, dict):
        raise ValueError(f"{path}: not a detector checkpoint (holds a {type(obj).__name__})")
    if obj.get("format") == CHECKPOINT_FORMAT:
        meta = {"name": obj.get("name"), "num_classes": obj.get("num_classes"),
                "kwargs": obj.get("kwargs") or {}}
        return obj["state_dict"], meta
    if "state_dict" in obj and isinstance(obj["state_dict"], dict):  # a Lightning checkpoint
        state = obj["state_dict"]
        if any(k.startswith("model.") for k in state):
            state = {k[len("model."):]: v for k, v in state.items() if k.startswith("model.")}
        hp = obj.get("hyper_parameters") or {}
        meta = {"name": hp.get("name"), "num_classes": hp.get("num_classes"),
                "kwargs": dict(hp.get("detector_kwargs") or {})}
        for src, dst in (("image_min_size", "min_size"), ("image_max_size", "max_size")):
            if hp.get(src) is not None:
                meta["kwargs"].setdefault(dst, hp[src])
        return state, meta
    if all(isinstance(v, torch.Tensor) for v in obj.values()):  # a bare state dict
        return obj, {}
    raise ValueError(f"{path}: no model weights found (keys: {sorted(obj)[:8]})")


def _class_rows_layout(key: str) -> tuple[str, int] | None:
    """How a class-dependent head tensor lays out its rows: ``("anchor_major", 1)`` for
    ``(anchors, classes)`` (FCOS, RetinaNet, SSD classification heads), ``("class_major", k)``
    for ``(classes, k)`` (Faster R-CNN's box predictor); ``None`` for any other tensor."""
    if "classification_head" in key:
        return "anchor_major", 1
    if "box_predictor.cls_score" in key:
        return "class_major", 1
    if "box_predictor.bbox_pred" in key:
        return "class_major", 4
    return None


def grow_class_rows(old: torch.Tensor, new: torch.Tensor, key: str, old_classes: int,
                    new_classes: int) -> torch.Tensor:
    """A class-dependent head tensor for more classes: the old classes' rows copied into
    ``new`` (a freshly initialised tensor of the larger model), the added classes' rows kept.

    Args:
        old: the checkpoint's tensor, rows for ``old_classes``.
        new: the model's tensor, rows for ``new_classes`` (same trailing shape).
        key: its state-dict key (selects the row layout).
        old_classes: classes of the checkpoint, background included.
        new_classes: classes of the model (> ``old_classes``).

    Returns:
        The merged tensor (a copy of ``new``).

    Raises:
        ValueError: when the tensor is not a known class-dependent head tensor or the shapes
            do not fit the layout.
    """
    layout = _class_rows_layout(key)
    if layout is None or old.shape[1:] != new.shape[1:]:
        raise ValueError(f"{key}: {tuple(old.shape)} → {tuple(new.shape)} is not a class-head "
                         "tensor that can grow")
    kind, k = layout
    rows_old, rows_new = old.shape[0], new.shape[0]
    if kind == "anchor_major":
        anchors = rows_old // old_classes
        if anchors * old_classes != rows_old or anchors * new_classes != rows_new:
            raise ValueError(f"{key}: {rows_old} and {rows_new} rows do not fit "
                             f"{old_classes} → {new_classes} classes")
        out = new.detach().clone().view(anchors, new_classes, *new.shape[1:])
        out[:, :old_classes] = old.view(anchors, old_classes, *old.shape[1:])
    else:
        if rows_old != old_classes * k or rows_new != new_classes * k:
            raise ValueError(f"{key}: {rows_old} and {rows_new} rows do not fit "
                             f"{old_classes} → {new_classes} classes × {k}")
        out = new.detach().clone()
        out[:rows_old] = old
    return out.reshape(new.shape)


def load_weights_only(path: str | Path, map_location: str | torch.device = "cpu") -> Any:
    """``torch.load(path, weights_only=True)``, with a one-line error naming the file.

    Raises:
        ValueError: the file is empty, not a torch file, truncated, or holds objects a
            weights-only load refuses (the message gives torch's reason, without its advice to
            load unsafely).
    """
    path = Path(path)
    try:
        return torch.load(path, map_location=map_location, weights_only=True)
    except Exception as exc:  # noqa: BLE001 - unpickling errors, truncated or non-torch files
        head = b""
        if path.is_file():
            with path.open("rb") as fh:
                head = fh.read(2)
        if path.is_file() and not head:
            reason = "the file is empty"
        elif head and head != b"PK" and head[:1] != b"\x80":
            reason = "not a torch file"
        else:
            lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
            reason = next((ln for ln in lines if "weights_only" not in ln
                           and not ln.startswith("(")), type(exc).__name__)
        raise ValueError(f"{path}: cannot be read as a weights-only torch checkpoint "
                         f"({reason})") from None


def load_detector(
    name: str | None,
    checkpoint_path: str | Path,
    num_classes: int | None = None,
    map_location: str | torch.device = "cpu",
    grow_classes: bool = False,
    **kwargs: Any,
) -> nn.Module:
    """Builds a zoo detector and loads local weights into it, safely.

    The file is read with ``torch.load(..., weights_only=True)`` (no arbitrary code runs).
    Accepted: a file from :func:`save_detector`, a Lightning checkpoint of
    :class:`spikefuse.lit.DetectorModule` (its ``model.`` weights), or a bare state dict.

    Args:
        name: the zoo name; ``None`` to take the one stored in the checkpoint.
        checkpoint_path: the local file.
        num_classes: the number of classes; ``None`` for the stored one (else 2).
        map_location: where the tensors go.
        grow_classes: allow a checkpoint with fewer classes than ``num_classes``: its classes
            keep their head rows (:func:`grow_class_rows`) and the added classes start from
            the model's initialisation — to go on training a drone detector with the
            distractor classes.
        **kwargs: :func:`build_detector` keyword arguments; they override the stored ones.

    Returns:
        The model in evaluation mode.

    Raises:
        ValueError: when the file is missing or unreadable, is not a detector checkpoint, the
            name is unknown or differs from the stored one, or the weights do not fit the model.
    """
    path = Path(checkpoint_path)
    if not path.is_file():
        raise ValueError(f"no such checkpoint: {path}")
    obj = load_weights_only(path, map_location)
    state, meta = _extract_state_dict(obj, path)
    stored = meta.get("name")
    if name is None:
        if stored is None:
            raise ValueError(f"{path}: the checkpoint does not name its model; pass name")
        name = stored
    _check_name(name)
    if stored is not None and stored != name:
        raise ValueError(f"{path}: holds a {stored!r} model, not {name!r}")
    stored_classes = meta.get("num_classes") or 2
    if num_classes is None:
        num_classes = stored_classes
    build_kwargs = {**(meta.get("kwargs") or {}), **kwargs}
    model = build_detector(name, num_classes=num_classes, **build_kwargs)
    if grow_classes and stored_classes != num_classes:
        if stored_classes > num_classes:
            raise ValueError(f"{path}: holds {stored_classes} classes; grow_classes cannot "
                             f"shrink it to {num_classes}")
        own = model.state_dict()
        state = {k: grow_class_rows(v, own[k], k, stored_classes, num_classes)
                 if k in own and own[k].shape != v.shape else v for k, v in state.items()}
    try:
        model.load_state_dict(state, strict=True)
    except RuntimeError as exc:
        raise ValueError(f"{path}: the weights do not fit {name!r} with {num_classes} classes: "
                         f"{str(exc)[:500]}") from exc
    return model.eval()


def count_parameters(model: nn.Module) -> int:
    """Number of parameters of a model."""
    return sum(p.numel() for p in model.parameters())


def checkpoint_bytes(model: nn.Module) -> int:
    """Size in bytes of a model's state dict as :func:`torch.save` writes it."""
    buf = io.BytesIO()
    torch.save(model.state_dict(), buf)
    return buf.getbuffer().nbytes


__all__ = ["CHECKPOINT_FORMAT", "DETECTION_CLASSES", "DETECTOR_NAMES", "DRONE_LABEL",
           "TinyBackbone", "build_detector", "checkpoint_bytes", "count_parameters",
           "grow_class_rows", "load_detector", "save_detector"]
