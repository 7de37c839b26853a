"""``spikefuse demo``: the protocol's chases, end to end (oracle CNN, tiny, one or two seeds)."""

from __future__ import annotations

import csv

import cv2

from spikefuse.cli import main

TINY = ["demo", "--oracle", "--seconds", "0.5", "--size", "96x72", "--worlds", "sparse-forest",
        "dense-forest", "--trajectories", "straight", "escape", "--seeds", "0", "--jobs", "1",
        "--modes", "cnn", "fused"]
ARGS = [*TINY, "--cnn-latency-ms", "30"]


def test_demo_runs_the_cells_writes_its_outputs_and_keeps_them(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main([*ARGS, "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    names = ["results.csv", "paths_sparse-forest.png", "paths_dense-forest.png",
             "accuracy_latency.png", "chase_fused.mp4"]
    assert sorted(p.name for p in out.iterdir()) == sorted(names)  # no temporary left
    with (out / "results.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert [(r["world"], r["trajectory"], r["mode"]) for r in rows] == [
        (w, t, m) for w in ("sparse-forest", "dense-forest") for t in ("straight", "escape")
        for m in ("cnn", "fused")]
    assert {r["seed"] for r in rows} == {"0"}
    # the table: per forest and mode the mean time in view of its two chases
    for world in ("sparse-forest", "dense-forest"):
        for mode in ("cnn", "fused"):
            mean = sum(float(r["in_view"]) for r in rows
                       if r["world"] == world and r["mode"] == mode) / 2
            line = next(x for x in printed.splitlines()
                        if x.split()[:3] == [world, mode, "2"])
            assert float(line.split()[3]) == round(mean, 3)
    assert "streams of the fused chase in the video (dense-forest, escape, seed 0)" in printed
    cap = cv2.VideoCapture(str(out / "chase_fused.mp4"))
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) >= 12  # 30 fps × 0.5 s
    frames = []
    while (ok := cap.read())[0]:
        frames.append(ok[1])
    cap.release()
    # the frame is drawn at half brightness; only the events (and the caption, rows < 20) are
    # white
    assert max(int((f[20:] > 200).all(axis=2).sum()) for f in frames) > 0
    # a second run does not replace them without --overwrite
    before = {n: (out / n).read_bytes() for n in names}
    assert main([*ARGS, "--out", str(out)]) == 1
    assert "pass --overwrite" in capsys.readouterr().err
    assert {n: (out / n).read_bytes() for n in names} == before
    # at the protocol's latency, given (the default)
    assert main([*TINY, "--out", str(out), "--overwrite", "--worlds", "sparse-forest",
                 "--seeds", "0", "1"]) == 0
    with (out / "results.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert {(r["world"], r["seed"]) for r in rows} == {("sparse-forest", "0"),
                                                      ("sparse-forest", "1")}
    assert len(rows) == 8
    printed = capsys.readouterr().out
    assert "world sparse-forest × 2 trajectories (straight, escape) × 2 seeds (0, 1) × 2 modes " \
        "(cnn, fused)" in printed
    assert "latency 118.0 ms (given, the protocol's)" in printed
    # a CNN output comes 118 ms after the latest frame (30 fps) when the engine took it
    assert all(118.0 <= float(r["median_latency_ms"]) <= 118.0 + 1000 / 30
               for r in rows if r["mode"] == "cnn")


def test_demo_refuses_bad_settings_before_writing(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main([*ARGS, "--jobs", "0", "--out", str(out)]) == 1
    assert "--jobs must be ≥ 1" in capsys.readouterr().err
    assert main([*ARGS, "--seeds", "1", "-2", "--out", str(out)]) == 1
    assert "--seeds must be ≥ 0" in capsys.readouterr().err
    assert main([*TINY, "--cnn-latency-ms", "measured", "--out", str(out)]) == 1
    assert "the oracle has no latency of its own" in capsys.readouterr().err
    assert main([*ARGS, "--worlds", "moon", "--out", str(out)]) == 1
    assert "unknown world 'moon'" in capsys.readouterr().err
    assert main([*ARGS[:1], *ARGS[2:], "--detector", str(tmp_path / "none.pt"),
                 "--out", str(out)]) == 1
    assert "no such checkpoint file" in capsys.readouterr().err
    assert not out.exists()


def test_a_world_given_as_a_file_names_its_figure_by_the_file(tmp_path):
    from spikefuse.sim.world import worlds_dir

    world = tmp_path / "my-forest.yaml"
    world.write_text((worlds_dir() / "sparse-forest.yaml").read_text())
    out = tmp_path / "demo"
    assert main([*ARGS[:ARGS.index("--worlds")], "--worlds", str(world), "--trajectories",
                 "straight", "--seeds", "0", "--cnn-latency-ms", "30", "--jobs", "1",
                 "--out", str(out)]) == 0
    assert sorted(p.name for p in out.iterdir()) == sorted(
        ["results.csv", "paths_my-forest.png", "accuracy_latency.png", "chase_fused.mp4"])


def test_a_measured_latency_times_the_shipped_detector_and_is_used(tmp_path, capsys,
                                                                    monkeypatch):
    from spikefuse.detect.infer import default_checkpoint
    from spikefuse.sim import chase_protocol

    calls = []

    def measure(detector, verifier, size):
        calls.append((detector, verifier, size))
        return 30.0

    monkeypatch.setattr(chase_protocol, "measure_chase_cnn_latency_ms", measure)
    out = tmp_path / "demo"
    assert main(["demo", "--seconds", "0.5", "--size", "96x72", "--worlds", "sparse-forest",
                 "--trajectories", "straight", "--seeds", "0", "--jobs", "1",
                 "--cnn-latency-ms", "measured", "--out", str(out)]) == 0
    assert calls == [(str(default_checkpoint()), "none", (96, 72))]
    assert "latency 30.0 ms (measured on this host, 1 thread)" in capsys.readouterr().out
    with (out / "results.csv").open() as fh:
        cnn = [r for r in csv.DictReader(fh) if r["mode"] == "cnn"]
    assert all(30.0 <= float(r["median_latency_ms"]) <= 30.0 + 1000 / 30 for r in cnn)


def test_the_printout_names_the_part_flown(tmp_path, capsys, monkeypatch):
    from spikefuse.cli.demo_cmd import describe_part
    from spikefuse.sim import chase

    worlds = ["sparse-forest", "dense-forest"]
    assert describe_part(worlds, ["zigzag", "escape"], [0], ["cnn", "alg2", "fused"], True) == (
        "12 chases, the demo's default part of the protocol (--full: the whole, 120 chases): "
        "2 worlds (sparse-forest, dense-forest) × 2 trajectories (zigzag, escape) × seed 0 × "
        "3 modes (cnn, alg2, fused); at these tracker settings the event readout is never "
        "offered, so fused flies the cnn-track chases (cnn-track not flown)")
    full = describe_part(worlds, ["straight", "sinusoid", "zigzag", "escape"], [0, 1, 2],
                         ["cnn", "cnn-track", "alg2", "fused", "falanga"], False)
    assert full == ("120 chases, the whole protocol: 2 worlds (sparse-forest, dense-forest) × "
                    "4 trajectories (straight, sinusoid, zigzag, escape) × 3 seeds (0, 1, 2) × "
                    "5 modes (cnn, cnn-track, alg2, fused, falanga)")
    # both flown: the chases are compared row by row (the SNN's latency pinned: it is measured
    # per chase, and a CNN result's hand-over epoch may depend on it)
    monkeypatch.setattr(chase, "measure_filter_latency_ms", lambda cfg: 0.08)
    out = tmp_path / "demo"
    assert main(["demo", "--oracle", "--seconds", "0.5", "--size", "96x72", "--worlds",
                 "dense-forest", "--trajectories", "escape", "--jobs", "1", "--modes",
                 "cnn-track", "fused", "--cnn-latency-ms", "30", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    part = ("2 chases, a part of the protocol chosen by the flags (the whole: --full, 120 "
            "chases): world dense-forest × trajectory escape × seed 0 × 2 modes (cnn-track, "
            "fused); at these tracker settings the event readout is never offered, so fused "
            "flies the cnn-track chases (both flown, compared below)")
    assert f"[2/3] {part}\n" in printed
    assert f"[3/3] closed-loop chases: {part}\n" in printed
    assert "fused and cnn-track: 1 of 1 chases alike row for row" in printed
