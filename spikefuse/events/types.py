"""The event type and the conventions every spikefuse module follows.

This module is the one place that states the conventions (see docs/design.md):

- Image coordinates: ``x`` is the column (0 … W−1, left to right), ``y`` the row (0 … H−1, top to
  bottom). A position is ``(x, y)`` in pixels. Tensors are ``(B, C, H, W)``.
- Events are a numpy structured array of :data:`EVENT_DTYPE`: ``t`` (int64, µs), ``x``, ``y``
  (uint16), ``p`` (int8, 1 = ON, 0 = OFF). These are tonic's field names, so tonic arrays go in as
  they are (:func:`as_events` converts their integer widths). Timestamps never decrease within a
  stream.
- Sensor size is ``(W, H)`` — width first, like tonic.
- Self-velocity is the image-plane speed of the static scene, ``(v_h, v_v)`` in px/s
  (magnitudes); depth is metres per pixel, 0 or non-finite meaning unknown.
- Time: an epoch of ``epoch_us`` µs (default 3780) is the filter's output period; slow streams
  (IMU, depth, frames) are sampled and held: an epoch uses the latest reading at or before its
  start, the first reading if none came yet.
"""

from __future__ import annotations

import numpy as np

EVENT_DTYPE = np.dtype([("t", np.int64), ("x", np.uint16), ("y", np.uint16), ("p", np.int8)])
"""The one event dtype: ``t`` µs (int64), ``x``/``y`` px (uint16), ``p`` polarity (int8, 1 = ON)."""

EVENT_FIELDS = ("t", "x", "y", "p")
DEFAULT_EPOCH_US = 3780
"""Default epoch duration in µs (the paper's 3.78 ms FPGA epoch)."""

_INT_KINDS = ("i", "u")


def empty_events(n: int = 0) -> np.ndarray:
    """Returns a zeroed event array of length ``n`` with :data:`EVENT_DTYPE`."""
    return np.zeros(int(n), dtype=EVENT_DTYPE)


def make_events(t, x, y, p=None) -> np.ndarray:
    """Builds an event array from per-field sequences, in the order given (not sorted, not
    checked for order: :func:`validate_events` checks it).

    Args:
        t: timestamps in µs, shape ``(N,)``.
        x: columns in px, shape ``(N,)``.
        y: rows in px, shape ``(N,)``.
        p: polarities (1 = ON, 0 = OFF; -1 is read as OFF), shape ``(N,)``; all ON when ``None``.

    Returns:
        A structured array of :data:`EVENT_DTYPE`, shape ``(N,)``.

    Raises:
        ValueError: when the fields differ in length or hold values that do not fit the dtype.
    """
    t = np.asarray(t)
    x = np.asarray(x)
    y = np.asarray(y)
    p = np.ones(t.shape, dtype=np.int8) if p is None else np.asarray(p)
    n = t.shape[0] if t.ndim == 1 else -1
    for name, arr in (("t", t), ("x", x), ("y", y), ("p", p)):
        if arr.ndim != 1 or arr.shape[0] != n:
            raise ValueError(
                f"event field {name!r} has shape {arr.shape}; every field must be 1-D of the "
                f"same length as 't' ({t.shape})"
            )
    out = empty_events(n)
    out["t"] = _checked_int(t, "t", np.int64)
    out["x"] = _checked_int(x, "x", np.uint16)
    out["y"] = _checked_int(y, "y", np.uint16)
    out["p"] = _polarity(p)
    return out


def _checked_int(arr: np.ndarray, name: str, dtype) -> np.ndarray:
    if arr.size == 0:
        return arr.astype(dtype)
    if arr.dtype.kind == "f":
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"event field {name!r} holds non-finite values")
        if not np.all(arr == np.round(arr)):
            raise ValueError(f"event field {name!r} holds non-integer values; expected integers")
    elif arr.dtype.kind not in _INT_KINDS + ("b",):
        raise ValueError(f"event field {name!r} has dtype {arr.dtype}; expected integers")
    info = np.iinfo(dtype)
    lo, hi = arr.min(), arr.max()
    if lo < info.min or hi > info.max:
        raise ValueError(
            f"event field {name!r} holds values in [{lo}, {hi}], outside {np.dtype(dtype).name}"
        )
    return arr.astype(dtype)


def _polarity(p: np.ndarray) -> np.ndarray:
    if p.dtype.kind == "b":
        return p.astype(np.int8)
    p = _checked_int(p, "p", np.int64)
    if p.size and not np.all((p == 0) | (p == 1) | (p == -1)):
        bad = np.unique(p[(p != 0) & (p != 1) & (p != -1)])[:5]
        raise ValueError(f"event field 'p' must be 1 (ON) or 0/-1 (OFF); found {bad.tolist()}")
    return (p > 0).astype(np.int8)


def as_events(arr) -> np.ndarray:
    """Converts any structured array with fields ``t, x, y, p`` (tonic's, for one) to
    :data:`EVENT_DTYPE`. Returns ``arr`` itself when it already has the dtype (no copy).

    Raises:
        ValueError: when a field is missing or its values do not fit.
    """
    arr = np.asarray(arr)
    if arr.dtype == EVENT_DTYPE:
        return arr
    names = arr.dtype.names
    if names is None:
        raise ValueError(
            f"events must be a structured array with fields {EVENT_FIELDS}; got dtype {arr.dtype}"
        )
    missing = [f for f in ("t", "x", "y") if f not in names]
    if missing:
        raise ValueError(f"events are missing field(s) {missing}; found fields {list(names)}")
    if arr.ndim != 1:
        raise ValueError(f"events must be 1-D; got shape {arr.shape}")
    return make_events(arr["t"], arr["x"], arr["y"], arr["p"] if "p" in names else None)


def validate_events(events, sensor_size: tuple[int, int] | None = None) -> np.ndarray:
    """Checks that ``events`` is a valid event stream and returns it unchanged.

    Args:
        events: structured array that should have :data:`EVENT_DTYPE`.
        sensor_size: ``(W, H)`` in px; when given, every ``x < W`` and ``y < H``.

    Returns:
        ``events`` (the same object).

    Raises:
        ValueError: naming the problem: not a structured array, a missing field, a field of the
            wrong dtype, not 1-D, a polarity other than 0/1, a coordinate outside the sensor, or a
            decreasing timestamp (with its index).
    """
    if not isinstance(events, np.ndarray):
        raise ValueError(f"events must be a numpy structured array; got {type(events).__name__}")
    names = events.dtype.names
    if names is None:
        raise ValueError(
            f"events must be a structured array with fields {EVENT_FIELDS}; got dtype "
            f"{events.dtype}"
        )
    missing = [f for f in EVENT_FIELDS if f not in names]
    if missing:
        raise ValueError(f"events are missing field(s) {missing}; found fields {list(names)}")
    for f in EVENT_FIELDS:
        want = EVENT_DTYPE.fields[f][0]
        got = events.dtype.fields[f][0]
        if got != want:
            raise ValueError(
                f"event field {f!r} has dtype {got}, expected {want}; convert with as_events()"
            )
    if events.ndim != 1:
        raise ValueError(f"events must be 1-D; got shape {events.shape}")
    if events.size == 0:
        return events
    p = events["p"]
    if p.min() < 0 or p.max() > 1:
        raise ValueError("event field 'p' must be 0 (OFF) or 1 (ON)")
    if sensor_size is not None:
        width, height = check_sensor_size(sensor_size)
        x_max, y_max = int(events["x"].max()), int(events["y"].max())
        if x_max >= width:
            i = int(np.argmax(events["x"] >= width))
            raise ValueError(
                f"event {i} has x={int(events['x'][i])} outside the sensor (width {width})"
            )
        if y_max >= height:
            i = int(np.argmax(events["y"] >= height))
            raise ValueError(
                f"event {i} has y={int(events['y'][i])} outside the sensor (height {height})"
            )
    t = events["t"]
    i = first_decrease(t)
    if i is not None:
        raise ValueError(
            f"timestamps decrease at event {i}: t={int(t[i])} µs after t={int(t[i - 1])} µs"
        )
    return events


def first_decrease(t: np.ndarray) -> int | None:
    """Index ``i`` of the first timestamp smaller than the one before it, or ``None`` when
    ``t`` never decreases."""
    dec = np.flatnonzero(t[1:] < t[:-1])
    return int(dec[0]) + 1 if dec.size else None


def check_sensor_size(sensor_size) -> tuple[int, int]:
    """Validates a ``(W, H)`` sensor size and returns it as a tuple of ints.

    Raises:
        ValueError: when it is not two positive integers that fit uint16 coordinates.
    """
    try:
        width, height = (int(v) for v in sensor_size)
    except (TypeError, ValueError, OverflowError):
        raise ValueError(f"sensor_size must be (W, H); got {sensor_size!r}") from None
    if width != sensor_size[0] or height != sensor_size[1]:
        raise ValueError(f"sensor_size must be integers (W, H); got {sensor_size!r}")
    if not (0 < width <= 65536 and 0 < height <= 65536):
        raise ValueError(f"sensor_size (W, H) must be positive and ≤ 65536; got {sensor_size!r}")
    return width, height
