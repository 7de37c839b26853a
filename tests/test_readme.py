"""Every code block of README.md runs as written: the shell commands are the ones ``.ci/run``
runs (CI executes them on a clean checkout), and each Python block runs on its own, in a
fresh namespace, in a folder holding the files it names (a simulated ``run.h5``; a short
``clip.mp4`` with its ``clip.csv`` labels)."""

from __future__ import annotations

import csv
import re

import cv2
import numpy as np
import pytest

from tests.conftest import REPO_ROOT

FENCE = re.compile(r"^```(\w*)\n(.*?)^```", re.S | re.M)


def readme_blocks() -> list[tuple[str, str]]:
    """``(language, code)`` of each fenced block of README.md, in order."""
    return FENCE.findall((REPO_ROOT / "README.md").read_text())


def shell_commands(code: str) -> list[str]:
    """The commands of a shell block, without trailing comments."""
    out = []
    for line in code.splitlines():
        cmd = re.sub(r"\s+#.*$", "", line).strip()
        if cmd and not cmd.startswith("#"):
            out.append(cmd)
    return out


def test_readme_has_only_shell_and_python_blocks():
    langs = [lang for lang, _ in readme_blocks()]
    assert langs.count("bash") >= 1 and langs.count("python") >= 2
    assert set(langs) <= {"bash", "python"}, f"a README block this test cannot run: {langs}"


def test_shell_blocks_are_what_ci_runs():
    ci = [line.strip() for line in (REPO_ROOT / ".ci" / "run").read_text().splitlines()]
    commands = [c for lang, code in readme_blocks() if lang == "bash"
                for c in shell_commands(code)]
    assert len(commands) == 2  # install + main job, tests
    for cmd in commands:
        assert cmd in ci, f"README command not run by .ci/run: {cmd}"


def _write_run_h5(path):
    from spikefuse.events.hdf5_writer import write_hdf5
    from spikefuse.snn.synthetic import SceneConfig, render_scene

    scene = render_scene(SceneConfig(width=64, height=48, duration_us=40_000,
                                     velocity_px_s=(0.0, 0.0), prey=True, prey_radius_px=4.0,
                                     prey_velocity_px_s=(300.0, 0.0), seed=1))
    write_hdf5(scene.recording, path)


def _write_clip(video, labels, frames=12, size=(96, 72)):
    """A dark square moving right on a bright, slightly noisy background; its boxes."""
    rng = np.random.default_rng(2)
    w, h = size
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"mp4v"), 30.0, (w, h))
    assert writer.isOpened()
    with labels.open("w", newline="") as fh:
        out = csv.writer(fh)
        out.writerow(["frame", "present", "x", "y", "w", "h"])
        for f in range(frames):
            img = rng.integers(180, 200, size=(h, w, 3), dtype=np.uint8)
            x, y = 10 + 4 * f, 30
            img[y:y + 10, x:x + 14] = 20
            writer.write(img)
            out.writerow([f, 1, x, y, 14, 10])
    writer.release()


@pytest.mark.parametrize("index", range(sum(lang == "python" for lang, _ in readme_blocks())))
def test_python_block_runs_as_written(index, tmp_path, monkeypatch, capsys):
    code = [c for lang, c in readme_blocks() if lang == "python"][index]
    if "run.h5" in code:
        _write_run_h5(tmp_path / "run.h5")
    if "clip.mp4" in code:
        _write_clip(tmp_path / "clip.mp4", tmp_path / "clip.csv")
    monkeypatch.chdir(tmp_path)
    exec(compile(code, f"README.md python block {index + 1}", "exec"), {"__name__": "readme"})
    printed = capsys.readouterr().out
    assert printed.strip(), "the block printed nothing"
    if "res.reports" in code:
        assert {line.split()[0] for line in printed.splitlines()} >= {"snn", "cnn", "fused"}
