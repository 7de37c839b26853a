"""Numba kernels of the event-driven filter (:class:`~spikefuse.snn.streaming.StreamingFilter`).

State kept between events of one epoch (persistent, allocated once per filter):

- layer 1: ``bits`` ``(H, ceil(W/64))`` uint64 with ``binarize`` (bit ``x & 63`` of word
  ``x >> 6`` of row ``y``; ``row_any`` ``(H,)`` marks rows with bits), else ``cnt`` ``(H, W)``
  int32 counts;
- ``eh`` ``(H, W)`` — layer-2H membrane potentials ``E_h`` (sparse path only);
- ``evt`` ``(W, H)`` — layer-2V potentials ``E_v`` stored *transposed*, so the ``s`` neurons above
  an event are contiguous in memory (sparse path only);
- ``touched`` ``(H·W,)`` int32 — flat indices ``y·W + x`` of the pixels whose first event of the
  epoch was scattered, in arrival order;
- ``st`` int64 ``(4,)`` — ``[n_touched, n_scattered_events, dense_flag, n_counted_events]``.

Every kernel evaluates the layer-2 test as ``(float64(E) − I_v) − I_d > θ``, exactly
:func:`spikefuse.snn.config.layer2_spikes`, or its exact integer equivalent ``E ≥ t``
(:func:`spikefuse.snn.streaming.min_spiking_excitation`). Depth inhibition is evaluated per
visited pixel from the raw depth map (:func:`depth_inhibition_at`, identical to
:func:`spikefuse.snn.config.depth_bins`), so no ``H × W`` inhibition map is built per epoch.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from llvmlite import ir
from numba.core import types
from numba.extending import intrinsic

# st layout
ST_TOUCHED = 0
ST_SCATTERED = 1
ST_DENSE = 2
ST_COUNTED = 3


@numba.njit(cache=True, nogil=True, inline="always")
def depth_inhibition_at(d, step, table, k_d):
    """``D[min(K_d, floor(d / Δ_d))]`` for known depth (finite, > 0), ``D[0]`` otherwise."""
    v = np.float64(d)
    if v > 0.0 and v < math.inf:
        q = math.floor(v / step)
        if q >= k_d:
            return table[k_d]
        return table[np.int64(q)]
    return table[0]


@numba.njit(cache=True, nogil=True)
def check_coordinates(xs, ys, width, height):
    """Index of the first event outside the sensor, or -1 (a branch-free max pass first)."""
    mx = np.int64(0)
    my = np.int64(0)
    for i in range(xs.shape[0]):
        mx = max(mx, np.int64(xs[i]))
        my = max(my, np.int64(ys[i]))
    if mx < width and my < height:
        return -1
    for i in range(xs.shape[0]):
        if xs[i] >= width or ys[i] >= height:
            return i
    return -1


@numba.njit(cache=True, nogil=True)
def push_events(xs, ys, ps, pol, binarize, span, max_scatter, cnt, eh, evt, touched, st):
    """Layer 1: counts the events and (sparse path) scatters their span weights.

    Args:
        xs, ys: event columns / rows (inside the sensor), shape ``(N,)``.
        ps: polarities (1 ON, 0 OFF), shape ``(N,)``.
        pol: 0 counts every event, 1 only ON, 2 only OFF.
        binarize: only the first event at a pixel drives layer 2.
        span: ``s``.
        max_scatter: once this many events were scattered in the epoch, the epoch switches to the
            dense path (no more scattering; the counts carry on). 0 = dense from the start.
        cnt, eh, evt, touched, st: the filter state (module docstring).
    """
    height, width = cnt.shape
    n_t = st[ST_TOUCHED]
    n_s = st[ST_SCATTERED]
    dense = st[ST_DENSE]
    n_c = st[ST_COUNTED]
    for i in range(xs.shape[0]):
        p = ps[i]
        if pol == 1 and p != 1:
            continue
        if pol == 2 and p != 0:
            continue
        x = np.int64(xs[i])
        y = np.int64(ys[i])
        c = cnt[y, x]
        cnt[y, x] = c + 1
        n_c += 1
        if dense != 0:
            continue
        if c != 0 and binarize:
            continue
        if n_s >= max_scatter:
            dense = 1
            continue
        if c == 0:
            touched[n_t] = y * width + x
            n_t += 1
        n_s += 1
        hi = min(x + span, width)
        for xx in range(x, hi):
            eh[y, xx] += 1
        lo = max(y - span + 1, 0)
        for yy in range(lo, y + 1):
            evt[x, yy] += 1
    st[ST_TOUCHED] = n_t
    st[ST_SCATTERED] = n_s
    st[ST_DENSE] = dense
    st[ST_COUNTED] = n_c


@numba.njit(cache=True, nogil=True)
def reset_scattered(touched, n_t, span, eh, evt):
    """Zeroes the layer-2 potentials of the first ``n_t`` touched pixels' span neurons."""
    height, width = eh.shape
    for i in range(n_t):
        q = touched[i]
        y = q // width
        x = q - y * width
        hi = min(x + span, width)
        for xx in range(x, hi):
            eh[y, xx] = 0
        lo = max(y - span + 1, 0)
        for yy in range(lo, y + 1):
            evt[x, yy] = 0


@numba.njit(cache=True, nogil=True)
def end_sparse(touched, n_t, span, i_vh, i_vv, theta, depth, has_depth, d_step, d_table, k_d,
               eh, evt, beta, row_hist, col_hist, maps, sh_map, sv_map, s3_map):
    """Layers 2–4 over the touched neurons only, then resets them (requires ``θ ≥ 0``).

    Every neuron with ``E_h > 0`` is visited once (its ``E_h`` is zeroed as it is visited, which
    marks it done); layer 3 needs ``E_h > 0`` and ``E_v > 0``, so no other neuron can spike in
    layer 3. With ``maps`` the ``E_v > 0`` neurons are visited as well to fill ``sv_map``.

    Layer 1 (counts or bits) is cleared by the caller.

    Returns:
        Number of layer-3 spikes; ``row_hist``/``col_hist`` (zeroed by the caller) are filled.
    """
    height, width = eh.shape
    n3 = 0
    for i in range(n_t):
        q = touched[i]
        y = q // width
        x = q - y * width
        hi = min(x + span, width)
        for xx in range(x, hi):
            e = eh[y, xx]
            if e == 0:
                continue
            eh[y, xx] = 0
            i_d = 0.0
            if has_depth:
                i_d = depth_inhibition_at(depth[y, xx], d_step, d_table, k_d)
            sh = (np.float64(e) - i_vh) - i_d > theta
            sv = (np.float64(evt[xx, y]) - i_vv) - i_d > theta
            if maps:
                sh_map[y, xx] = sh
                sv_map[y, xx] = sv
            if sh and sv:
                n3 += 1
                row_hist[y // beta] += 1
                col_hist[xx // beta] += 1
                if maps:
                    s3_map[y, xx] = True
    for i in range(n_t):
        q = touched[i]
        y = q // width
        x = q - y * width
        lo = max(y - span + 1, 0)
        for yy in range(lo, y + 1):
            if maps:
                e = evt[x, yy]
                if e != 0:
                    i_d = 0.0
                    if has_depth:
                        i_d = depth_inhibition_at(depth[yy, x], d_step, d_table, k_d)
                    sv_map[yy, x] = (np.float64(e) - i_vv) - i_d > theta
            evt[x, yy] = 0
    return n3


@numba.njit(cache=True, nogil=True)
def end_dense(cnt, binarize, span, i_vh, i_vv, theta, depth, has_depth, d_step, d_table, k_d,
              beta, row_hist, col_hist, maps, sh_map, sv_map, s3_map, colsum):
    """Layers 2–4 over the whole count frame in one pass, zeroing the counts.

    Rows are visited bottom-up; ``colsum[x]`` holds ``E_v[y, x] = Σ_{k<s} b[y+k, x]`` and a running
    sum along the row gives ``E_h[y, x] = Σ_{k<s} b[y, x−k]``. ``colsum`` (int64 ``(W,)``) must be
    zero on entry and is zero on return.

    Returns:
        Number of layer-3 spikes; ``row_hist``/``col_hist`` (zeroed by the caller) are filled.
    """
    height, width = cnt.shape
    skip_zero = theta >= 0.0 and not maps
    n3 = 0
    for y in range(height - 1, -1, -1):
        if binarize:
            for x in range(width):
                colsum[x] += min(cnt[y, x], 1)
        else:
            for x in range(width):
                colsum[x] += cnt[y, x]
        yo = y + span
        if yo < height:
            if binarize:
                for x in range(width):
                    colsum[x] -= min(cnt[yo, x], 1)
                    cnt[yo, x] = 0
            else:
                for x in range(width):
                    colsum[x] -= cnt[yo, x]
                    cnt[yo, x] = 0
        run = 0
        for x in range(width):
            if binarize:
                run += min(cnt[y, x], 1)
                if x >= span:
                    run -= min(cnt[y, x - span], 1)
            else:
                run += cnt[y, x]
                if x >= span:
                    run -= cnt[y, x - span]
            ev = colsum[x]
            if skip_zero and (run == 0 or ev == 0):
                continue
            i_d = 0.0
            if has_depth:
                i_d = depth_inhibition_at(depth[y, x], d_step, d_table, k_d)
            sh = (np.float64(run) - i_vh) - i_d > theta
            sv = (np.float64(ev) - i_vv) - i_d > theta
            if maps:
                sh_map[y, x] = sh
                sv_map[y, x] = sv
            if sh and sv:
                n3 += 1
                row_hist[y // beta] += 1
                col_hist[x // beta] += 1
                if maps:
                    s3_map[y, x] = True
    for y in range(min(span, height)):
        for x in range(width):
            cnt[y, x] = 0
    for x in range(width):
        colsum[x] = 0
    return n3


@numba.njit(cache=True, nogil=True)
def excitation_candidates(cnt, binarize, span, theta):
    """``E_h``, ``E_v`` at every pixel where both exceed ``θ`` (the only pixels that can spike in
    layer 3 for any non-negative tables), for calibration.

    Args:
        cnt: count frame ``(H, W)`` (not modified).
        binarize, span, theta: filter settings.

    Returns:
        ``(flat_index int64, e_h int32, e_v int32)`` arrays of the candidates (rows bottom-up).
    """
    height, width = cnt.shape
    colsum = np.zeros(width, dtype=np.int64)
    n_max = height * width
    idx = np.empty(n_max, dtype=np.int64)
    out_h = np.empty(n_max, dtype=np.int32)
    out_v = np.empty(n_max, dtype=np.int32)
    n = 0
    for y in range(height - 1, -1, -1):
        for x in range(width):
            c = cnt[y, x]
            colsum[x] += min(c, 1) if binarize else c
        yo = y + span
        if yo < height:
            for x in range(width):
                c = cnt[yo, x]
                colsum[x] -= min(c, 1) if binarize else c
        run = 0
        for x in range(width):
            c = cnt[y, x]
            run += min(c, 1) if binarize else c
            if x >= span:
                c = cnt[y, x - span]
                run -= min(c, 1) if binarize else c
            if np.float64(run) > theta and np.float64(colsum[x]) > theta:
                idx[n] = y * width + x
                out_h[n] = run
                out_v[n] = colsum[x]
                n += 1
    return idx[:n].copy(), out_h[:n].copy(), out_v[:n].copy()


# ---- bit-parallel path (binarize) ---------------------------------------------------------------
#
# Layer 1 is a bitmap ``bits`` (H, ceil(W/64)) uint64: bit ``x & 63`` of word ``x >> 6`` of row
# ``y`` is ``b[y, x]``. Layer-2 potentials are computed at epoch end for 64 neurons at a time as
# bit-sliced counters (``planes[j]`` holds bit ``j`` of the count of each of the 64 pixels):
# ``E_v`` as a running sum over rows (bottom-up: add row ``y``, subtract row ``y + s``), ``E_h`` as
# the sum of the row word shifted by ``0 … s−1``. ``S = E ≥ t`` with the integer threshold ``t``
# that is exactly equivalent to the float test (the float expression is monotone in ``E``).


@intrinsic
def popcount64(typingctx, x):
    """Number of set bits of a uint64 (LLVM ``ctpop``)."""
    if x != types.uint64:
        return None

    def codegen(context, builder, signature, args):
        return builder.ctpop(args[0])

    return types.uint64(types.uint64), codegen


@intrinsic
def trailing_zeros64(typingctx, x):
    """Index of the lowest set bit of a non-zero uint64 (LLVM ``cttz``)."""
    if x != types.uint64:
        return None

    def codegen(context, builder, signature, args):
        return builder.cttz(args[0], ir.Constant(ir.IntType(1), 0))

    return types.uint64(types.uint64), codegen


_ONE = np.uint64(1)
_ZERO = np.uint64(0)
_ALL = np.uint64(0xFFFFFFFFFFFFFFFF)


@numba.njit(cache=True, nogil=True)
def push_bits(xs, ys, ps, pol, span, max_scatter, bits, row_any, eh, evt, touched, st):
    """Layer 1 with ``binarize``: marks each pixel's first event in ``bits`` (and its row in
    ``row_any``, uint8 ``(H,)``) and, on the sparse path, scatters that event's span weights
    (see :func:`push_events`)."""
    width = eh.shape[1]
    n_t = st[ST_TOUCHED]
    n_s = st[ST_SCATTERED]
    dense = st[ST_DENSE]
    n_c = st[ST_COUNTED]
    for i in range(xs.shape[0]):
        p = ps[i]
        if pol == 1 and p != 1:
            continue
        if pol == 2 and p != 0:
            continue
        x = np.int64(xs[i])
        y = np.int64(ys[i])
        n_c += 1
        wi = x >> 6
        m = _ONE << np.uint64(x & 63)
        word = bits[y, wi]
        if word & m:
            continue
        bits[y, wi] = word | m
        row_any[y] = 1
        if dense != 0:
            continue
        if n_s >= max_scatter:
            dense = 1
            continue
        touched[n_t] = y * width + x
        n_t += 1
        n_s += 1
        hi = min(x + span, width)
        for xx in range(x, hi):
            eh[y, xx] += 1
        lo = max(y - span + 1, 0)
        for yy in range(lo, y + 1):
            evt[x, yy] += 1
    st[ST_TOUCHED] = n_t
    st[ST_SCATTERED] = n_s
    st[ST_DENSE] = dense
    st[ST_COUNTED] = n_c


@numba.njit(cache=True, nogil=True)
def clear_bits_touched(touched, n_t, width, bits):
    """Clears the layer-1 bits of the touched pixels (sparse path); ``touched`` holds
    ``y·W + x``."""
    for i in range(n_t):
        q = np.int64(touched[i])
        y = q // width
        x = q - y * width
        bits[y, x >> 6] &= ~(_ONE << np.uint64(x & 63))


@numba.njit(cache=True, nogil=True)
def clear_cnt_touched(touched, n_t, cnt):
    """Zeroes the layer-1 counts of the touched pixels (sparse path)."""
    width = cnt.shape[1]
    for i in range(n_t):
        q = touched[i]
        y = q // width
        cnt[y, q - y * width] = 0


@numba.njit(cache=True, nogil=True, inline="always")
def _add_bit(planes, off, n_planes, b):
    carry = b
    for j in range(n_planes):
        c = planes[off + j]
        planes[off + j] = c ^ carry
        carry = c & carry


@numba.njit(cache=True, nogil=True, inline="always")
def _sub_bit(planes, off, n_planes, b):
    borrow = b
    for j in range(n_planes):
        c = planes[off + j]
        planes[off + j] = c ^ borrow
        borrow = (~c) & borrow


@numba.njit(cache=True, nogil=True, inline="always")
def _ge_const(planes, off, n_planes, t):
    """Bit mask of the 64 counters ``≥ t`` (``t`` an int64)."""
    if t <= 0:
        return _ALL
    if t >= (np.int64(1) << n_planes):
        return _ZERO
    gt = _ZERO
    eq = _ALL
    for jj in range(n_planes):
        j = n_planes - 1 - jj
        c = planes[off + j]
        if (t >> j) & 1:
            eq &= c
        else:
            gt |= eq & c
            eq &= ~c
    return gt | eq


@numba.njit(cache=True, nogil=True, inline="always")
def _extract(planes, off, n_planes, bit):
    e = np.int64(0)
    for j in range(n_planes):
        e |= np.int64((planes[off + j] >> bit) & _ONE) << j
    return e


@numba.njit(cache=True, nogil=True, inline="always")
def _row_word(bits, y, w):
    if w < 0:
        return _ZERO
    return bits[y, w]


@numba.njit(cache=True, nogil=True)
def end_bitset(bits, width, span, n_planes, t_h, t_v, i_vh, i_vv, theta, depth, has_depth,
               d_step, d_table, k_d, beta, row_hist, col_hist, maps, sh_map, sv_map, s3_map,
               vplanes, hplanes):
    """Layers 2–4 from the layer-1 bitmap, 64 neurons at a time; clears ``bits``.

    Args:
        bits: layer-1 bitmap ``(H, ceil(W/64))`` uint64.
        width: ``W`` (bits at or beyond it are ignored).
        span: ``s``.
        n_planes: bit planes of the counters (``2**n_planes > s``).
        t_h, t_v: the smallest ``E_h`` / ``E_v`` that spike with the *smallest* depth
            inhibition (exact thresholds when ``has_depth`` is false).
        i_vh, i_vv, theta, depth, has_depth, d_step, d_table, k_d: inhibition inputs; with depth
            every candidate pixel is re-tested with its own ``I_d`` by the exact float test.
        beta, row_hist, col_hist: histogram bin width and outputs (zeroed by the caller).
        maps, sh_map, sv_map, s3_map: optional bool maps ``(H, W)`` to fill.
        vplanes: uint64 scratch ``(nw·n_planes,)``, zero on entry and on return.
        hplanes: uint64 scratch ``(n_planes,)``.

    Returns:
        Number of layer-3 spikes.
    """
    height, nw = bits.shape
    tail = width - (nw - 1) * 64
    last_mask = _ALL if tail == 64 else (_ONE << np.uint64(tail)) - _ONE
    q_max = (span - 1) >> 6
    skip_h = t_h >= 1
    skip_v = t_v >= 1
    n3 = 0
    for y in range(height - 1, -1, -1):
        yo = y + span
        for w in range(nw):
            a = bits[y, w]
            if a != _ZERO:
                _add_bit(vplanes, w * n_planes, n_planes, a)
            if yo < height:
                r = bits[yo, w]
                if r != _ZERO:
                    _sub_bit(vplanes, w * n_planes, n_planes, r)
                    bits[yo, w] = _ZERO
        for w in range(nw):
            voff = w * n_planes
            v_any = _ZERO
            for j in range(n_planes):
                v_any |= vplanes[voff + j]
            h_any = _ZERO
            for ww in range(w - q_max - 1, w + 1):
                h_any |= _row_word(bits, y, ww)
            need_h = h_any != _ZERO or not skip_h
            need_v = v_any != _ZERO or not skip_v
            if not maps and not (need_h and need_v):
                continue
            if not (need_h or need_v):
                continue
            valid = last_mask if w == nw - 1 else _ALL
            for j in range(n_planes):
                hplanes[j] = _ZERO
            if h_any != _ZERO:
                for k in range(span):
                    q = k >> 6
                    rr = np.uint64(k & 63)
                    cur = _row_word(bits, y, w - q)
                    if rr == _ZERO:
                        term = cur
                    else:
                        term = (cur << rr) | (_row_word(bits, y, w - q - 1) >> (np.uint64(64) - rr))
                    if term != _ZERO:
                        _add_bit(hplanes, 0, n_planes, term)
            sh = _ge_const(hplanes, 0, n_planes, t_h) & valid
            sv = _ge_const(vplanes, voff, n_planes, t_v) & valid
            if maps:
                cand = sh | sv
                while cand != _ZERO:
                    b = trailing_zeros64(cand)
                    cand &= cand - _ONE
                    x = w * 64 + np.int64(b)
                    ok_h = (sh >> b) & _ONE != _ZERO
                    ok_v = (sv >> b) & _ONE != _ZERO
                    if has_depth:
                        i_d = depth_inhibition_at(depth[y, x], d_step, d_table, k_d)
                        if ok_h:
                            e = _extract(hplanes, 0, n_planes, b)
                            ok_h = (np.float64(e) - i_vh) - i_d > theta
                        if ok_v:
                            e = _extract(vplanes, voff, n_planes, b)
                            ok_v = (np.float64(e) - i_vv) - i_d > theta
                    sh_map[y, x] = ok_h
                    sv_map[y, x] = ok_v
                    if ok_h and ok_v:
                        s3_map[y, x] = True
                        n3 += 1
                        row_hist[y // beta] += 1
                        col_hist[x // beta] += 1
                continue
            c = sh & sv
            if c == _ZERO:
                continue
            if has_depth:
                while c != _ZERO:
                    b = trailing_zeros64(c)
                    c &= c - _ONE
                    x = w * 64 + np.int64(b)
                    i_d = depth_inhibition_at(depth[y, x], d_step, d_table, k_d)
                    e_h = _extract(hplanes, 0, n_planes, b)
                    e_v = _extract(vplanes, voff, n_planes, b)
                    if ((np.float64(e_h) - i_vh) - i_d > theta
                            and (np.float64(e_v) - i_vv) - i_d > theta):
                        n3 += 1
                        row_hist[y // beta] += 1
                        col_hist[x // beta] += 1
            else:
                cnt = np.int64(popcount64(c))
                n3 += cnt
                row_hist[y // beta] += cnt
                while c != _ZERO:
                    b = trailing_zeros64(c)
                    c &= c - _ONE
                    col_hist[(w * 64 + np.int64(b)) // beta] += 1
    for y in range(min(span, height)):
        for w in range(nw):
            bits[y, w] = _ZERO
    for i in range(vplanes.shape[0]):
        vplanes[i] = _ZERO
    return n3


@numba.njit(cache=True, nogil=True, inline="always")
def _ge4(p0, p1, p2, p3, t):
    """Mask of the 64 4-bit counters ``(p3 p2 p1 p0) ≥ t``."""
    if t <= 0:
        return _ALL
    if t >= 16:
        return _ZERO
    gt = _ZERO
    eq = _ALL
    if t & 8:
        eq &= p3
    else:
        gt |= eq & p3
        eq &= ~p3
    if t & 4:
        eq &= p2
    else:
        gt |= eq & p2
        eq &= ~p2
    if t & 2:
        eq &= p1
    else:
        gt |= eq & p1
        eq &= ~p1
    if t & 1:
        eq &= p0
    else:
        gt |= eq & p0
        eq &= ~p0
    return gt | eq


@numba.njit(cache=True, nogil=True)
def end_bitset4(bits, row_any, width, span, t_h, t_v, i_vh, i_vv, theta, depth, has_depth,
                d_step, d_table, k_d, beta, row_hist, col_hist, vplanes):
    """:func:`end_bitset` specialised for ``s ≤ 15`` (4 bit planes in registers), no layer
    maps, one pass per row, and rows without bits (``row_any``, cleared here) skipped.

    ``vplanes`` has ``4·nw`` words, zero on entry and on return.
    """
    height, nw = bits.shape
    tail = width - (nw - 1) * 64
    last_mask = _ALL if tail == 64 else (_ONE << np.uint64(tail)) - _ONE
    skip_h = t_h >= 1
    left_mask = ~((_ONE << np.uint64(65 - span)) - _ONE) if span > 1 else _ZERO
    n3 = 0
    for y in range(height - 1, -1, -1):
        yo = y + span
        has_add = row_any[y] != 0
        has_sub = yo < height and row_any[yo] != 0
        if not has_add and skip_h:
            # E_h = 0 in this row: nothing spikes; only E_v needs row yo removed
            if has_sub:
                for w in range(nw):
                    r = bits[yo, w]
                    if r != _ZERO:
                        o = 4 * w
                        c = r
                        v = vplanes[o]
                        vplanes[o] = v ^ c
                        c = (~v) & c
                        v = vplanes[o + 1]
                        vplanes[o + 1] = v ^ c
                        c = (~v) & c
                        v = vplanes[o + 2]
                        vplanes[o + 2] = v ^ c
                        c = (~v) & c
                        vplanes[o + 3] ^= c
                        bits[yo, w] = _ZERO
                row_any[yo] = 0
            continue
        prev = _ZERO
        for w in range(nw):
            a = bits[y, w]
            r = _ZERO
            if has_sub:
                r = bits[yo, w]
            o = 4 * w
            v0 = vplanes[o]
            v1 = vplanes[o + 1]
            v2 = vplanes[o + 2]
            v3 = vplanes[o + 3]
            if (a | r) != _ZERO:
                c = a
                n = v0 ^ c
                c = v0 & c
                v0 = n
                n = v1 ^ c
                c = v1 & c
                v1 = n
                n = v2 ^ c
                c = v2 & c
                v2 = n
                v3 ^= c
                c = r
                n = v0 ^ c
                c = (~v0) & c
                v0 = n
                n = v1 ^ c
                c = (~v1) & c
                v1 = n
                n = v2 ^ c
                c = (~v2) & c
                v2 = n
                v3 ^= c
                vplanes[o] = v0
                vplanes[o + 1] = v1
                vplanes[o + 2] = v2
                vplanes[o + 3] = v3
                if r != _ZERO:
                    bits[yo, w] = _ZERO
            p = prev
            prev = a
            mv = _ge4(v0, v1, v2, v3, t_v)
            if w == nw - 1:
                mv &= last_mask
            if mv == _ZERO:
                continue
            # every E_h of this word ≤ its events + the events in the s−1 px on its left
            if np.int64(popcount64(a) + popcount64(p & left_mask)) < t_h:
                continue
            h0 = a
            h1 = _ZERO
            h2 = _ZERO
            h3 = _ZERO
            for k in range(1, span):
                kk = np.uint64(k)
                c = (a << kk) | (p >> (np.uint64(64) - kk))
                n = h0 ^ c
                c = h0 & c
                h0 = n
                n = h1 ^ c
                c = h1 & c
                h1 = n
                n = h2 ^ c
                c = h2 & c
                h2 = n
                h3 ^= c
            m = _ge4(h0, h1, h2, h3, t_h) & mv
            if m == _ZERO:
                continue
            if has_depth:
                while m != _ZERO:
                    b = trailing_zeros64(m)
                    m &= m - _ONE
                    x = w * 64 + np.int64(b)
                    i_d = depth_inhibition_at(depth[y, x], d_step, d_table, k_d)
                    e_h = np.int64(((h0 >> b) & _ONE) | (((h1 >> b) & _ONE) << _ONE)
                                   | (((h2 >> b) & _ONE) << np.uint64(2))
                                   | (((h3 >> b) & _ONE) << np.uint64(3)))
                    e_v = np.int64(((v0 >> b) & _ONE) | (((v1 >> b) & _ONE) << _ONE)
                                   | (((v2 >> b) & _ONE) << np.uint64(2))
                                   | (((v3 >> b) & _ONE) << np.uint64(3)))
                    if ((np.float64(e_h) - i_vh) - i_d > theta
                            and (np.float64(e_v) - i_vv) - i_d > theta):
                        n3 += 1
                        row_hist[y // beta] += 1
                        col_hist[x // beta] += 1
            else:
                cnt = np.int64(popcount64(m))
                n3 += cnt
                row_hist[y // beta] += cnt
                while m != _ZERO:
                    b = trailing_zeros64(m)
                    m &= m - _ONE
                    col_hist[(w * 64 + np.int64(b)) // beta] += 1
        if has_sub:
            row_any[yo] = 0
    for y in range(min(span, height)):
        if row_any[y] != 0:
            for w in range(nw):
                bits[y, w] = _ZERO
            row_any[y] = 0
    for i in range(vplanes.shape[0]):
        vplanes[i] = _ZERO
    return n3
