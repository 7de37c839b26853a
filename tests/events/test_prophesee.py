"""Prophesee RAW (EVT 2.0 / 3.0) and DAT files written with faery, read back by
spikefuse.events.prophesee."""

from __future__ import annotations

import numpy as np
import pytest

faery = pytest.importorskip("faery", reason="faery is not installed (pip install "
                            "spikefuse[prophesee])")

from faery.extension import dat, evt  # noqa: E402

from spikefuse.events import prophesee as pr  # noqa: E402
from spikefuse.events.epochs import iter_epochs  # noqa: E402

W, H = 640, 480


def _events(rng, n=20_000, span_us=40_000_000):
    ev = np.zeros(n, dtype=faery.events_stream.EVENTS_DTYPE)
    ev["t"] = np.sort(rng.integers(0, span_us, n))
    ev["x"], ev["y"] = rng.integers(0, W, n), rng.integers(0, H, n)
    ev["on"] = rng.integers(0, 2, n).astype(bool)
    return ev


def write_file(path, version, ev):
    if version.startswith("evt"):
        with evt.Encoder(path, version, False, (W, H), True) as enc:
            enc.write({"events": ev})
    else:
        dtype = np.dtype([("t", "=u8"), ("x", "=u2"), ("y", "=u2"), ("payload", "u1")])
        with dat.Encoder(path, version, "cd", False, (W, H)) as enc:
            enc.write(ev.astype(dtype, casting="unsafe"))
    return path


@pytest.mark.parametrize("version,name", [("evt3", "a.raw"), ("evt2", "b.raw"),
                                          ("dat2", "c.dat")])
def test_files_read_back(tmp_path, version, name):
    rng = np.random.default_rng(11)
    ev = _events(rng)
    path = write_file(tmp_path / name, version, ev)
    with pr.read_prophesee(path) as rec:
        assert rec.sensor_size == (W, H)  # from the header
        assert rec.provenance["format"] == f"prophesee-{version}"
        assert rec.provenance["decoder"].startswith("faery ")
        got = rec.events.read_all()
        np.testing.assert_array_equal(got["t"], ev["t"].astype(np.int64))
        np.testing.assert_array_equal(got["x"], ev["x"])
        np.testing.assert_array_equal(got["y"], ev["y"])
        np.testing.assert_array_equal(got["p"], ev["on"].astype(np.int8))


def test_streaming_windows_and_epochs_equal_the_whole_read(tmp_path):
    rng = np.random.default_rng(12)
    ev = _events(rng, 30_000, 3_000_000)
    path = write_file(tmp_path / "s.raw", "evt3", ev)
    with pr.read_prophesee(path, block_events=4000) as rec:
        whole = rec.events.read_all()
        src = rec.events
        edges = np.linspace(src.t_first_us, src.t_last_us + 1, 23).astype(np.int64)
        parts = [src.read_time(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:],
                                                               strict=True)]
        np.testing.assert_array_equal(np.concatenate(parts), whole)
        # a backwards jump restarts the decoder
        np.testing.assert_array_equal(src.read_time(int(edges[2]), int(edges[3])), parts[2])
        streamed = list(src.iter_epochs(3780))
        ref = list(iter_epochs(whole, 3780))
        assert len(streamed) == len(ref)
        for a, b in zip(streamed, ref, strict=True):
            assert (a.index, a.t_start_us, a.t_end_us) == (b.index, b.t_start_us, b.t_end_us)
            np.testing.assert_array_equal(a.events, b.events)


def test_hand_built_evt2_stream(tmp_path):
    """EVT 2.0 words per the format spec: TIME_HIGH (type 0x8, t >> 6) and CD_ON/CD_OFF (type
    0x1/0x0: 6-bit time low, 11-bit x, 11-bit y)."""
    t = np.array([5, 70, 70, 200, 5000])
    x = np.array([1, 2, 600, 3, 639])
    y = np.array([4, 5, 479, 6, 0])
    p = np.array([1, 0, 1, 1, 0])
    words, high = [], None
    for ti, xi, yi, pi in zip(t, x, y, p, strict=True):
        if ti >> 6 != high:
            high = int(ti >> 6)
            words.append((0x8 << 28) | high)
        words.append((int(pi) << 28) | ((int(ti) & 0x3F) << 22) | (int(xi) << 11) | int(yi))
    path = tmp_path / "hand.raw"
    path.write_bytes(b"% evt 2.0\n% format EVT2;width=640;height=480\n% end\n"
                     + np.asarray(words, "<u4").tobytes())
    with pr.read_prophesee(path) as rec:
        got = rec.events.read_all()
        assert rec.provenance["format"] == "prophesee-evt2"
        np.testing.assert_array_equal(got["t"], t)
        np.testing.assert_array_equal(got["x"], x)
        np.testing.assert_array_equal(got["y"], y)
        np.testing.assert_array_equal(got["p"], p)


def _one_line(exc, path):
    msg = str(exc.value)
    assert "\n" not in msg and str(path) in msg, msg


def test_damaged_files_give_one_line_errors(tmp_path):
    rng = np.random.default_rng(13)
    ev = _events(rng, 5000)
    good = write_file(tmp_path / "g.raw", "evt3", ev).read_bytes()
    head = good.index(b"\n", good.index(b"% geometry")) + 1
    cases = {
        "empty.raw": (b"", "empty file"),
        "noheader.raw": (good[head:], "names no EVT version"),
        "garbage.raw": (rng.integers(0, 256, 999, dtype=np.uint8).tobytes(),
                        "names no EVT version"),
        "odd.raw": (good[: head + 1001], "truncated"),
        "unterminated.raw": (b"% evt 3.0\n% format EVT3;wid", "truncated inside the text"),
    }
    mangled = bytearray(good)
    mangled[head + 3000: head + 7000] = rng.integers(0, 256, 4000, dtype=np.uint8).tobytes()
    cases["mangled.raw"] = (bytes(mangled), None)
    for name, (blob, match) in cases.items():
        path = tmp_path / name
        path.write_bytes(blob)
        with pytest.raises(ValueError, match=match) as exc:
            with pr.read_prophesee(path) as rec:
                rec.events.read_all()
        _one_line(exc, path)
    gdat = write_file(tmp_path / "g.dat", "dat2", ev).read_bytes()
    bad = bytearray(gdat)
    bad[200:4000] = rng.integers(0, 256, 3800, dtype=np.uint8).tobytes()
    for name, blob in {"mangled.dat": bytes(bad), "short.dat": gdat[:-3]}.items():
        path = tmp_path / name
        path.write_bytes(blob)
        with pytest.raises(ValueError) as exc:
            with pr.read_prophesee(path) as rec:
                rec.events.read_all()
        _one_line(exc, path)


def test_sensor_size_argument_and_missing(tmp_path):
    path = tmp_path / "nosize.raw"
    path.write_bytes(b"% evt 3.0\n" + np.array([0x8000, 0x6001, 0x0002, 0x2003], "<u2").tobytes())
    with pytest.raises(ValueError, match="pass sensor_size"):
        pr.read_prophesee(path)
    with pr.read_prophesee(path, sensor_size=(16, 8)) as rec:
        got = rec.events.read_all()
        assert rec.sensor_size == (16, 8)
        assert got.tolist() == [(1, 3, 2, 0)]
