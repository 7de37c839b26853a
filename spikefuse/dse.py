"""Design-space exploration: the paper's sweeps (section 3.3) as cells of a grid.

A sweep is a YAML file (``configs/dse/*.yaml``)::

    name: span
    sources:                       # the sequences every setting is tried on
      sim: {worlds: [sparse-forest, dense-forest], seeds: [0, 1, 2], seconds: 3.0,
            size: [320, 240], trajectory: zigzag, prey_distance_m: 5.0}
      videos: {root: ../shared/data/drone-videos, classes: [drone], split: val,
               max_videos: 3, max_frames: 150}
    grid:                          # every combination is a setting
      span: [6, 8, 10, 12]
      velocity_noise_percent: [0]
      epoch_ms: [3.78]
      detector: [default]          # checkpoint paths, "default" (shipped) or "oracle"
      cnn_latency_ms: [measured]   # numbers, or "measured" (the detector's, on this host)
      anchor_radius_px: [fixed]    # Algorithm 2's radii (px); "fixed": from fixed.fusion
      snn_radius_px: [fixed]
    fixed: {hist_bin: 10, radius_px: 50, fusion: {anchor_radius_px: 40}}

A **cell** is one setting on one sequence (a sim world and seed, or one real video); the
seeds (sim) and videos are the replicates. Per cell the filter runs over the sequence with the
setting (the sim's true self-velocity with the paper's ``V·(1 ± n/100)`` noise, seeded per
cell; a real video's camera is static: zero velocity), the fused and CNN-only timelines run
(:func:`spikefuse.fusion.track.track_recording`), and one CSV row holds the three streams'
metrics. Sim sequences are simulated once into ``<out>/sequences``; detections are cached
per sequence and detector in ``<out>/detections`` (the CNN's answer for a frame does not
depend on the SNN's setting).
"""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import itertools
import json
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

GRID_KEYS = ("span", "velocity_noise_percent", "epoch_ms", "detector", "cnn_latency_ms",
             "anchor_radius_px", "snn_radius_px")
"""The swept settings, in the cell id's order."""

GRID_DEFAULTS: dict[str, Any] = {"span": 10, "velocity_noise_percent": 0.0, "epoch_ms": 3.78,
                                 "detector": "default", "cnn_latency_ms": "measured",
                                 "anchor_radius_px": "fixed", "snn_radius_px": "fixed"}
"""Grid values when a sweep does not list a key; ``"fixed"`` radii come from ``fixed.fusion``
(else :class:`~spikefuse.fusion.FusionConfig`'s defaults)."""

FIXED_KEYS = ("hist_bin", "velocity_step_px", "velocity_bin_px_s", "radius_px", "fusion",
              "filter_preset", "snn_latency_ms")
"""Settings a sweep may fix: ``filter_preset`` (``rules`` or ``paper``,
:func:`~spikefuse.snn.defaults.filter_preset`: its tables and its ``found`` rule at the grid's
span and epoch; without it the filter is ``FilterConfig``'s defaults with the settings below
and its own ``found``); the filter's histogram bin ``β`` (px, default 1); its velocity bin,
either ``velocity_step_px`` (``Δ_v``, px swept per epoch, default 1) or ``velocity_bin_px_s``
(a bin of that many px/s: ``Δ_v = velocity_bin_px_s · τ``, so that the table's bins mean the
same self-velocities at every epoch length); ``snn_latency_ms`` (the SNN's latency per epoch,
ms; default: measured on the host, which moves the fused stream's timing a little from run to
run); the accuracy radius (px, 50) and
:class:`~spikefuse.fusion.FusionConfig` fields."""

RESULT_COLUMNS = (
    "cell_id", "sweep", "source", "sequence", "replicate", *GRID_KEYS, "cnn_latency_used_ms",
    "snn_accuracy", "snn_tracking", "snn_throughput_hz", "cnn_accuracy", "cnn_tracking",
    "cnn_throughput_hz", "fused_accuracy", "fused_tracking", "fused_throughput_hz",
    "fused_latency_ms", "fused_cnn_runs", "epochs", "seconds")
"""Columns of the results CSV."""


@dataclass(frozen=True)
class Sequence_:
    """One replicate: a sim world and seed, or a real video.

    Attributes:
        source: ``"sim"`` or ``"videos"``.
        name: e.g. ``sparse-forest/seed0`` or ``V_DRONE_012``.
        replicate: the seed (sim) or the video's index in the sweep (videos).
        spec: what builds it (the sim settings or the video path).
    """

    source: str
    name: str
    replicate: int
    spec: tuple[tuple[str, Any], ...]

    def get(self, key: str, default: Any = None) -> Any:
        """A spec value (lists and mappings come back decoded)."""
        return _thaw(dict(self.spec).get(key, default))


@dataclass(frozen=True)
class Cell:
    """One setting on one sequence.

    Attributes:
        sweep: the sweep's name.
        sequence: the replicate.
        setting: the grid values (:data:`GRID_KEYS`).
        fixed: the sweep's fixed settings.
    """

    sweep: str
    sequence: Sequence_
    setting: tuple[tuple[str, Any], ...]
    fixed: tuple[tuple[str, Any], ...] = field(default=())

    @property
    def cell_id(self) -> str:
        """A stable id from the sweep, sequence, setting and fixed settings (the resume key:
        a cell whose fixed settings changed is run again)."""
        parts = [self.sweep, self.sequence.name, list(self.setting)]
        if self.fixed:
            parts.append(list(self.fixed))
        text = json.dumps(parts, default=str)
        return hashlib.sha1(text.encode()).hexdigest()[:16]


def _thaw(v: Any) -> Any:
    return json.loads(v) if isinstance(v, str) and v[:1] in "[{" else v


def _freeze(d: dict[str, Any]) -> tuple[tuple[str, Any], ...]:
    return tuple(sorted((k, json.dumps(v) if isinstance(v, (dict, list)) else v)
                        for k, v in d.items()))


def load_sweep(path: str | Path) -> dict[str, Any]:
    """Reads and checks a sweep YAML (see the module notes).

    Raises:
        ValueError: for a missing file, unknown keys or empty lists.
    """
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"no such sweep config: {p}")
    cfg = yaml.safe_load(p.read_text()) or {}
    if not isinstance(cfg, dict):
        raise ValueError(f"{p}: a sweep config is a mapping")
    unknown = set(cfg) - {"name", "sources", "grid", "fixed"}
    if unknown:
        raise ValueError(f"{p}: unknown keys {sorted(unknown)}")
    grid = cfg.get("grid") or {}
    bad = set(grid) - set(GRID_KEYS)
    if bad:
        raise ValueError(f"{p}: unknown grid keys {sorted(bad)}; known: {list(GRID_KEYS)}")
    for k, v in grid.items():
        if not isinstance(v, list) or not v:
            raise ValueError(f"{p}: grid.{k} must be a non-empty list")
    bad = set(cfg.get("fixed") or {}) - set(FIXED_KEYS)
    if bad:
        raise ValueError(f"{p}: unknown fixed keys {sorted(bad)}; known: {list(FIXED_KEYS)}")
    if {"velocity_step_px", "velocity_bin_px_s"} <= set(cfg.get("fixed") or {}):
        raise ValueError(f"{p}: fix velocity_step_px or velocity_bin_px_s, not both")
    fixed = cfg.get("fixed") or {}
    if "filter_preset" in fixed:
        from spikefuse.snn.defaults import FILTER_PRESETS

        if fixed["filter_preset"] not in FILTER_PRESETS:
            raise ValueError(f"{p}: fixed.filter_preset must be one of {list(FILTER_PRESETS)}; "
                             f"got {fixed['filter_preset']!r}")
        if {"velocity_step_px", "velocity_bin_px_s"} & set(fixed):
            raise ValueError(f"{p}: fixed.filter_preset sets the velocity bins; drop "
                             "velocity_step_px / velocity_bin_px_s")
    sources = cfg.get("sources") or {}
    if not sources or set(sources) - {"sim", "videos"}:
        raise ValueError(f"{p}: sources must name 'sim' and/or 'videos'")
    cfg.setdefault("name", p.stem)
    cfg.setdefault("fixed", {})
    return cfg


def list_sequences(cfg: dict[str, Any], base: Path | None = None) -> list[Sequence_]:
    """The replicates of a sweep (sim worlds × seeds, then the videos).

    Args:
        cfg: the sweep (:func:`load_sweep`).
        base: folder relative video roots are resolved against (besides the usual rules of
            :func:`spikefuse.detect.data.resolve_data_root`).
    """
    out: list[Sequence_] = []
    sim = cfg["sources"].get("sim")
    if sim:
        for world in sim.get("worlds", ["sparse-forest"]):
            for seed in sim.get("seeds", [0, 1, 2]):
                spec = {k: v for k, v in sim.items() if k not in ("worlds", "seeds")}
                spec.update(world=world, seed=int(seed))
                out.append(Sequence_("sim", f"{world}/seed{seed}", int(seed), _freeze(spec)))
    vids = cfg["sources"].get("videos")
    if vids:
        from spikefuse.detect.data import list_videos, resolve_data_root, split_videos

        root = resolve_data_root(vids.get("root"))
        entries = list_videos(root, vids.get("classes", ["drone"]))
        split = vids.get("split", "val")
        if split != "all":
            entries = split_videos(entries, vids.get("val_fraction", 0.2), 0.0,
                                   vids.get("split_seed", 0))[split]
        entries = entries[: int(vids.get("max_videos", len(entries)))]
        for i, e in enumerate(entries):
            path = Path(e.root) / "videos" / f"{e.info.video}.mp4"
            spec = {"path": str(path), "max_frames": vids.get("max_frames"),
                    "event_mode": vids.get("event_mode", "dvs")}
            out.append(Sequence_("videos", e.info.video, i, _freeze(spec)))
    return out


def expand_cells(cfg: dict[str, Any], sequences: Sequence[Sequence_]) -> list[Cell]:
    """Every (setting × sequence) cell, in a stable order."""
    grid = {k: cfg["grid"].get(k, [GRID_DEFAULTS[k]]) for k in GRID_KEYS}
    fixed = _freeze(cfg.get("fixed", {}))
    cells = []
    for values in itertools.product(*(grid[k] for k in GRID_KEYS)):
        setting = tuple(zip(GRID_KEYS, values, strict=True))
        for seq in sequences:
            cells.append(Cell(cfg["name"], seq, setting, fixed))
    return cells


def setting_cells(cfg: dict[str, Any], sequences: Sequence[Sequence_],
                  setting: dict[str, Any]) -> list[Cell]:
    """The cells of one setting (a value per swept key; unnamed keys take the grid's first
    value, else :data:`GRID_DEFAULTS`) on every sequence — the cells :func:`expand_cells`
    gives that setting, with the same ids.

    Raises:
        ValueError: for a key that is not in :data:`GRID_KEYS`.
    """
    bad = set(setting) - set(GRID_KEYS)
    if bad:
        raise ValueError(f"unknown setting keys {sorted(bad)}; known: {list(GRID_KEYS)}")
    values = {k: cfg["grid"].get(k, [GRID_DEFAULTS[k]])[0] for k in GRID_KEYS}
    values.update(setting)
    frozen = tuple((k, values[k]) for k in GRID_KEYS)
    fixed = _freeze(cfg.get("fixed", {}))
    return [Cell(cfg["name"], seq, frozen, fixed) for seq in sequences]


def tune_search_space(cfg: dict[str, Any]) -> dict[str, list[Any]]:
    """The keys a search varies: every grid list with more than one value."""
    return {k: list(v) for k, v in cfg["grid"].items() if len(v) > 1}


TUNE_METRICS = ("fused_accuracy", "fused_tracking", "snn_accuracy", "snn_tracking",
                "cnn_accuracy", "cnn_tracking")
"""Row columns a Ray Tune search may maximise (their mean over the setting's sequences)."""


def tune_sweep(cfg: dict[str, Any], out: Path, samples: int, metric: str = "fused_tracking",
               jobs: int = 1, seed: int = 0, done: set[str] | None = None
               ) -> list[tuple[dict[str, Any], float, list[dict[str, Any]]]]:
    """A search over the sweep's grid with Ray Tune: ``samples`` settings drawn at random
    from the grid's values (:func:`tune_search_space`, ``tune.choice`` per key, seeded), each
    run on every sequence, ``jobs`` trials at a time; Ray must be initialised.

    Args:
        cfg: the sweep (:func:`load_sweep`).
        out: the sweep's folder (its sequences and detections; Tune keeps its own files in
            ``out/tune``).
        samples: settings to try (≥ 1).
        metric: the row column to maximise, one of :data:`TUNE_METRICS` (mean over the
            sequences).
        jobs: trials at a time (≥ 1).
        seed: the search's seed.
        done: cell ids already in the results (their cells are not run again; a setting drawn
            twice by concurrent trials gives its rows once).

    Returns:
        ``(setting, score, new rows)`` per trial, in the order Tune numbered them.

    Raises:
        ValueError: for a bad metric or count, or a grid with nothing to search.
    """
    from ray import tune
    from ray.tune.search.basic_variant import BasicVariantGenerator

    if metric not in TUNE_METRICS:
        raise ValueError(f"metric must be one of {list(TUNE_METRICS)}; got {metric!r}")
    if isinstance(samples, bool) or not isinstance(samples, int) or samples < 1:
        raise ValueError(f"samples must be an integer ≥ 1; got {samples!r}")
    space = tune_search_space(cfg)
    if not space:
        raise ValueError("the sweep's grid lists one value per key: nothing to search")
    sequences = list_sequences(cfg)
    skip = set(done or ())
    out = Path(out).resolve()

    def trial(config: dict[str, Any]) -> dict[str, Any]:
        rows, scores = [], []
        for cell in setting_cells(cfg, sequences, config):
            if cell.cell_id in skip:
                continue
            row = run_cell(cell, out)
            rows.append(row)
        for row in rows:
            scores.append(float(row[metric]))
        return {"score": float(np.mean(scores)) if scores else float("nan"), "rows": rows}

    tuner = tune.Tuner(
        tune.with_resources(trial, {"cpu": 1}),
        param_space={k: tune.choice(v) for k, v in space.items()},
        tune_config=tune.TuneConfig(num_samples=samples, metric="score", mode="max",
                                    max_concurrent_trials=jobs,
                                    search_alg=BasicVariantGenerator(random_state=seed)),
        run_config=tune.RunConfig(storage_path=str(out / "tune"), name=str(cfg["name"]),
                                  verbose=0))
    grid = tuner.fit()
    results = []
    seen: set[str] = set()
    for res in sorted(grid, key=lambda r: r.metrics.get("trial_id", "")):
        if res.error is not None:
            raise ValueError(f"a Tune trial failed: {' '.join(str(res.error).split())[:300]}")
        rows = [r for r in res.metrics["rows"] if r["cell_id"] not in seen]
        seen.update(r["cell_id"] for r in rows)
        setting = {k: res.config[k] for k in space}
        results.append((setting, float(res.metrics["score"]), rows))
    return results


def shard(cells: Sequence[Cell], spec: str | None) -> list[Cell]:
    """Cells of shard ``k/n`` (1-based ``k``): every n-th cell from the k-th.

    Raises:
        ValueError: for a malformed spec.
    """
    if spec is None:
        return list(cells)
    try:
        k, n = (int(v) for v in spec.split("/"))
    except ValueError:
        raise ValueError(f"--shard must look like k/n; got {spec!r}") from None
    if not 1 <= k <= n:
        raise ValueError(f"--shard k/n needs 1 ≤ k ≤ n; got {spec!r}")
    return [c for i, c in enumerate(cells) if i % n == k - 1]


def read_done(csv_path: Path) -> set[str]:
    """Cell ids already in a results CSV (for resuming)."""
    if not csv_path.exists():
        return set()
    with csv_path.open(newline="") as fh:
        return {row["cell_id"] for row in csv.DictReader(fh)}


def sequence_path(out: Path, seq: Sequence_) -> Path:
    """Where a sim sequence's recording is cached."""
    return out / "sequences" / f"{sequence_key(seq)}.h5"


def sequence_key(seq: Sequence_) -> str:
    """A file-name key of a sequence: its name and a hash of its spec (so a cache made with
    other settings is never reused)."""
    digest = hashlib.sha1(json.dumps(list(seq.spec), default=str).encode()).hexdigest()[:8]
    return f"{seq.name.replace('/', '_')}_{digest}"


def ensure_sim_sequence(out: Path, seq: Sequence_) -> Path:
    """Simulates a sim sequence once (open loop, events on) and returns its file."""
    from spikefuse.sim.predator import MotionProgram
    from spikefuse.sim.simulate import SimConfig, simulate
    from spikefuse.sim.trajectories import TrajectoryConfig

    path = sequence_path(out, seq)
    if path.exists():
        return path
    path.parent.mkdir(parents=True, exist_ok=True)
    w, h = seq.get("size", [320, 240])
    predator = seq.get("predator")
    kwargs = {}
    if predator:
        kwargs["predator"] = MotionProgram(**predator)
    trajectory = seq.get("trajectory", "zigzag")
    if isinstance(trajectory, dict):  # TrajectoryConfig fields
        try:
            trajectory = TrajectoryConfig(**trajectory)
        except TypeError as exc:
            raise ValueError(f"{seq.name}: trajectory: {exc} (fields of "
                             "spikefuse.sim.trajectories.TrajectoryConfig)") from None
    else:
        trajectory = TrajectoryConfig(kind=trajectory,
                                      speed_m_s=float(seq.get("prey_speed_m_s", 3.0)),
                                      start_distance_m=float(seq.get("prey_distance_m", 5.0)))
    cfg = SimConfig(world=seq.get("world"), seconds=float(seq.get("seconds", 3.0)), width=int(w),
                    height=int(h), seed=int(seq.get("seed")), trajectory=trajectory, **kwargs)
    tmp = path.with_suffix(".partial.h5")
    if tmp.exists():
        tmp.unlink()
    simulate(cfg, tmp, progress=False).close()
    tmp.rename(path)
    return path


def open_sequence(out: Path, seq: Sequence_):
    """The sequence's :class:`~spikefuse.events.Recording` (a sim file or a video)."""
    from spikefuse.events import open_recording

    if seq.source == "sim":
        return open_recording(ensure_sim_sequence(out, seq))
    mf = seq.get("max_frames")
    return open_recording(seq.get("path"), mode=seq.get("event_mode", "dvs"), labels="auto",
                          max_frames=None if mf is None else int(mf))


class DetectionCache:
    """Per-frame detections of one sequence and detector, kept in a JSON file.

    Args:
        path: the cache file.
        detect: the detector on one RGB frame.
    """

    def __init__(self, path: Path, detect) -> None:
        self.path = path
        self.detect = detect
        self.data: dict[str, list] = json.loads(path.read_text()) if path.exists() else {}
        self.dirty = False

    def __call__(self, key: str, rgb_fn):
        from spikefuse.fusion.timeline import Detection

        if key not in self.data:
            d = self.detect(rgb_fn())
            self.data[key] = [bool(d.found), None if d.box is None else list(d.box),
                              float(d.score)]
            self.dirty = True
        found, box, score = self.data[key]
        return Detection(bool(found), None if box is None else tuple(box), float(score))

    def save(self) -> None:
        if self.dirty:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            tmp = self.path.with_suffix(".tmp")
            tmp.write_text(json.dumps(self.data))
            tmp.replace(self.path)
            self.dirty = False


def _detector(name: str):
    """``(detect(rgb) -> Detection | None, label)``; ``None`` for the oracle."""
    if name == "oracle":
        return None, "oracle"
    from spikefuse.detect.infer import FrameDetector, default_checkpoint, resolve_verifier

    path = default_checkpoint() if name == "default" else Path(name)
    verifier = resolve_verifier("auto", path)
    det = FrameDetector.from_checkpoint(path, threads=1, verifier=verifier)
    return det, detector_label(name, path, verifier)


def detector_label(name: str, path: Path, verifier: Path | None = None) -> str:
    """The cache label of a detector: its name and a hash of the checkpoint's bytes and its
    verifier's (so a retrained checkpoint at the same path is never served the old one's
    detections)."""
    data = Path(path).read_bytes() + (b"" if verifier is None else Path(verifier).read_bytes())
    digest = hashlib.sha1(data).hexdigest()[:8]
    return f"{Path(name).stem if name != 'default' else name}-{digest}"


def velocity_step_px(fixed: dict[str, Any], epoch_us: int) -> float:
    """The filter's ``Δ_v`` (px per epoch) of a sweep's fixed settings (:data:`FIXED_KEYS`)."""
    if "velocity_bin_px_s" in fixed:
        return float(fixed["velocity_bin_px_s"]) * epoch_us / 1e6
    return float(fixed.get("velocity_step_px", 1.0))


def run_cell(cell: Cell, out: Path) -> dict[str, Any]:
    """Runs one cell and returns its CSV row (:data:`RESULT_COLUMNS`)."""
    import torch

    from spikefuse.events.series import SampleHoldSeries
    from spikefuse.fusion import Detection, FusionConfig
    from spikefuse.fusion.track import track_recording
    from spikefuse.sim.imu_emulation import noisy_self_velocity
    from spikefuse.snn.config import FilterConfig
    from spikefuse.snn.defaults import filter_preset

    torch.set_num_threads(1)
    s = dict(cell.setting)
    fixed = {k: _thaw(v) for k, v in cell.fixed}
    seq = cell.sequence
    rec = open_sequence(out, seq)
    try:
        epoch_us = int(round(float(s["epoch_ms"]) * 1000))
        if "filter_preset" in fixed:
            cfg = filter_preset(str(fixed["filter_preset"]), *rec.sensor_size,
                                epoch_us=epoch_us, hist_bin=int(fixed.get("hist_bin", 1)),
                                span=int(s["span"]))
        else:
            cfg = FilterConfig(width=rec.sensor_size[0], height=rec.sensor_size[1],
                               span=int(s["span"]), epoch_us=epoch_us,
                               hist_bin=int(fixed.get("hist_bin", 1)),
                               velocity_step_px=velocity_step_px(fixed, epoch_us))
        noise = float(s["velocity_noise_percent"])
        if noise > 0 and rec.self_velocity is not None:
            sv = rec.self_velocity.to_memory()
            rng = np.random.default_rng([int(seq.replicate), int(noise * 1000), 7])
            noisy = noisy_self_velocity(np.asarray(sv.values, dtype=np.float64), noise, rng)
            rec = dataclasses.replace(rec, self_velocity=SampleHoldSeries(sv.t_us, noisy))
        det, label = _detector(str(s["detector"]))
        truth = rec.ground_truth
        frames = rec.frames
        cache = DetectionCache(out / "detections" / label.replace("/", "_")
                               / f"{sequence_key(seq)}.json", det) if det else None

        def detect(i: int) -> Detection:
            if cache is None:
                st = truth.at(int(frames.t_us[i]))
                if not st.visible:
                    return Detection(False)
                x, y, w, h = (float(v) for v in st.box)
                return Detection(True, (x, y, x + w, y + h), 1.0)
            return cache(str(int(i)), lambda: np.asarray(frames.values[int(i)]))

        lat = s["cnn_latency_ms"]
        if lat == "measured":
            if det is None:
                raise ValueError("cnn_latency_ms 'measured' needs a detector, not the oracle")
            lat = _measured_latency(out, label, det, rec.sensor_size)
        fusion_kwargs = dict(fixed.get("fusion", {}))
        for key in ("anchor_radius_px", "snn_radius_px"):
            if s[key] != "fixed":
                fusion_kwargs[key] = float(s[key])
        fusion = FusionConfig(**fusion_kwargs)
        snn_lat = fixed.get("snn_latency_ms")
        res = track_recording(rec, cfg, detect, int(round(float(lat) * 1000)), fusion,
                              snn_latency_us=None if snn_lat is None else
                              int(round(float(snn_lat) * 1000)),
                              radius_px=float(fixed.get("radius_px", 50.0)),
                              detect_by_index=True)
        if cache is not None:
            cache.save()
    finally:
        rec.close()
    if res.reports is None:
        raise ValueError(f"{seq.name}: no ground truth to score against")
    row: dict[str, Any] = {"cell_id": cell.cell_id, "sweep": cell.sweep, "source": seq.source,
                           "sequence": seq.name, "replicate": seq.replicate, **s,
                           "cnn_latency_used_ms": float(lat)}
    for name, rep in res.reports.items():
        row[f"{name}_accuracy"] = rep.score.accuracy
        row[f"{name}_tracking"] = rep.tracking_accuracy
        row[f"{name}_throughput_hz"] = rep.score.throughput_hz
    n_ep = int(res.snn.epoch_end_us.size)
    runs = len(res.fused_timeline.cnn_runs)
    total = n_ep * res.snn_latency_us + runs * res.cnn_latency_us
    row["fused_latency_ms"] = total / (n_ep + runs) / 1000.0
    row["fused_cnn_runs"] = runs
    row["epochs"] = n_ep
    row["seconds"] = res.duration_us / 1e6
    return row


class CellRunner:
    """Runs cells of a sweep whose folder is ``out`` (one per worker of
    :func:`spikefuse.parallel.run_tasks`: ``CellRunner(out)`` is its factory).

    Args:
        out: the sweep's output folder (sequences, detections).
    """

    def __init__(self, out: str | Path) -> None:
        self.out = Path(out)

    def __call__(self, cell: Cell) -> dict[str, Any]:
        return run_cell(cell, self.out)


def _measured_latency(out: Path, label: str, det, size: tuple[int, int]) -> float:
    """The detector's median latency at ``size``, measured once and kept in ``out``."""
    path = out / "detections" / "latency.json"
    data = json.loads(path.read_text()) if path.exists() else {}
    key = f"{label}@{size[0]}x{size[1]}"
    if key not in data:
        data[key] = det.measure_latency_ms(size, repeats=5)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(data))
    return float(data[key])


def write_rows(csv_path: Path, rows: Iterable[dict[str, Any]]) -> None:
    """Appends rows to the results CSV (header first when new)."""
    new = not csv_path.exists()
    csv_path.parent.mkdir(parents=True, exist_ok=True)
    with csv_path.open("a", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(RESULT_COLUMNS), extrasaction="ignore")
        if new:
            w.writeheader()
        for row in rows:
            w.writerow(row)
