"""The imaging hot path's compiled loops (numba), one call per step and frame.

Each kernel is plain Python over numpy arrays, compiled on first use by :func:`get` (numba
is imported then, so importing tactiled stays cheap) and cached on disk beside this file, so
a later process loads it instead of compiling again. Outputs go into arrays the caller
allocates. The same functions, uncompiled, are the readable reference of what is computed.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np


def spots(block, cand, level, light, sat_dn, knee_dn, ox, oy, origin, g_out, centroid, area,
          sat):  # fmt: skip
    """Per element of a (K·rh, rw) uint8 ROI block (element i = rows i·rh … i·rh + rh − 1):
    g_out[i] = G / light, centroid[i] = (cx, cy), area[i] (pixels with E > 0) and sat[i]
    (pixels ≥ sat_dn), with E = f − light·level in float32 and sums in float64. G = ΣE; the
    centroid weighs each pixel by W = E²/(E + knee_dn), which leaves the threshold with zero
    slope (E's kink there pixel-locks the centroid) and is E − knee_dn + … on the spot.
    A row is evaluated only if one
    of its pixels is above the uint8 candidate table `cand` (⌊light_lo·level⌋, light_lo ≤
    light, capped below sat_dn): other rows can hold no E > 0 and no saturated pixel.
    Returns the number of saturated pixels."""
    k = g_out.shape[0]
    rw = block.shape[1]
    rh = block.shape[0] // k
    lf = np.float32(light)
    kf = np.float32(knee_dn)
    zero = np.float32(0.0)
    tiny = np.float32(1e-30)
    n_sat = 0
    flat = block.reshape(-1)
    flat_cand = cand.reshape(-1)
    n_el = rh * rw
    for i in range(k):
        g = 0.0
        w = 0.0
        mx = 0.0
        my = 0.0
        n_on = 0
        n_hot = 0
        # the whole ROI first (one long vectorised compare), then its rows
        el = flat[i * n_el : (i + 1) * n_el]
        el_cand = flat_cand[i * n_el : (i + 1) * n_el]
        hit = False
        for p in range(n_el):
            hit |= el[p] > el_cand[p]
        for r in range(rh if hit else 0):
            j = i * rh + r
            hit = False
            for c in range(rw):
                hit |= block[j, c] > cand[j, c]
            if not hit:
                continue
            # row sums in float32 (33 terms), element sums in float64; branch-free so the
            # row loop vectorises
            rg = zero
            rw_ = zero
            rx = zero
            for c in range(rw):
                f = block[j, c]
                e = max(np.float32(f) - lf * level[j, c], zero)
                we = e * e / max(e + kf, tiny)  # knee 0: W = E (0 where E = 0)
                rg += e
                rw_ += we
                rx += we * np.float32(c - ox)
                n_on += e > zero
                n_hot += f >= sat_dn
            g += rg
            w += rw_
            mx += rx
            my += rw_ * (r - oy)
        if w > 0.0:
            centroid[i, 0] = mx / w + origin[i, 0]
            centroid[i, 1] = my / w + origin[i, 1]
        else:  # no spot: no centroid
            centroid[i, 0] = np.nan
            centroid[i, 1] = np.nan
        g_out[i] = g / light
        area[i] = n_on
        sat[i] = n_hot
        n_sat += n_hot
    return n_sat


def background(flat, idx, sat_dn):
    """Sum of the pixels flat[idx] and how many of them are ≥ sat_dn."""
    total = 0
    n_hot = 0
    for j in range(idx.shape[0]):
        v = flat[idx[j]]
        total += v
        if v >= sat_dn:
            n_hot += 1
    return total, n_hot


def normal(g, knots, a, b, contact_n, no_spot_zero, fn):
    """fn[i] = a[i, s] + b[i, s]·g[i] on the segment s of element i's piecewise-linear
    curve that holds g[i] (knots (K, J) increasing; the end segments extend beyond the end
    knots); 0 where below contact_n, and where g[i] ≤ 0 if no_spot_zero."""
    k, j = knots.shape
    for i in range(k):
        x = g[i]
        s = 0
        while s < j - 2 and knots[i, s + 1] <= x:
            s += 1
        f = b[i, s] * x + a[i, s]
        if f < contact_n or (no_spot_zero and x <= 0.0):
            f = 0.0
        fn[i] = f


def tip(fn, g, centroid, ref, k_n_mm, mm_per_px, pos_mm, shear_centroid, nb_ptr, nb_idx,
        dead_needs, ft, dead):  # fmt: skip
    """Shear and the fingertip aggregates of one reading.

    ft[i] = k_n_mm[i]·(centroid[i] − ref[i])·mm_per_px where fn[i] > 0, else 0. Returns
    (ftotal, fmax, Σfn·x, Σfn·y, dead count) with x, y the spot displacement in mm
    (shear_centroid) or the element position pos_mm; dead[i] where g[i] ≤ 0 while at
    least dead_needs[i] of its neighbours nb_idx[nb_ptr[i]:nb_ptr[i + 1]] are in contact
    (only checked when there is contact)."""
    k = fn.shape[0]
    total = 0.0
    fmax = 0.0
    sx = 0.0
    sy = 0.0
    for i in range(k):
        f = fn[i]
        if f > 0.0:
            dx = (centroid[i, 0] - ref[i, 0]) * mm_per_px
            dy = (centroid[i, 1] - ref[i, 1]) * mm_per_px
            ft[i, 0] = k_n_mm[i, 0] * dx
            ft[i, 1] = k_n_mm[i, 1] * dy
            total += f
            fmax = max(fmax, f)
            if shear_centroid:
                sx += f * dx
                sy += f * dy
            else:
                sx += f * pos_mm[i, 0]
                sy += f * pos_mm[i, 1]
        else:
            ft[i, 0] = 0.0
            ft[i, 1] = 0.0
    n_dead = 0
    for i in range(k):
        dead[i] = False
        if total > 0.0 and g[i] <= 0.0:
            n = 0
            for p in range(nb_ptr[i], nb_ptr[i + 1]):
                if fn[nb_idx[p]] > 0.0:
                    n += 1
            if n >= dead_needs[i]:
                dead[i] = True
                n_dead += 1
    return total, fmax, sx, sy, n_dead


_PLAIN: dict[str, Callable[..., Any]] = {
    "spots": spots,
    "background": background,
    "normal": normal,
    "tip": tip,
}
# Reassociation lets the compiler vectorise the float sums (their order changes, at float
# rounding level; no other fast-math liberty: E is computed exactly as written).
_FASTMATH: dict[str, set[str]] = {"spots": {"reassoc"}}
_COMPILED: dict[str, Callable[..., Any]] = {}
_WARM: list[bool] = []


def warm() -> None:
    """Compile (or load from the disk cache) every kernel for the argument types the imaging
    path passes, so that no frame waits for the compiler (a first compile takes seconds)."""
    if _WARM:
        return
    u8 = np.zeros((2, 3), np.uint8)
    one = np.zeros((1, 2))
    n1 = np.zeros(1, np.int64)
    get("spots")(u8, u8, np.zeros((2, 3), np.float32), 1.0, 255, 16.0, 1.0, 0.5, one, np.empty(1),
                 np.empty((1, 2)), n1.copy(), n1.copy())  # fmt: skip
    get("background")(u8.reshape(-1), np.zeros(2, np.intp), 255)
    get("normal")(np.zeros(1), np.array([[0.0, 1.0]]), np.zeros((1, 1)), np.ones((1, 1)), 0.1,
                  False, np.empty(1))  # fmt: skip
    get("tip")(np.zeros(1), np.zeros(1), one, one, one + 1.0, 0.045, one, True,
               np.zeros(2, np.intp), np.zeros(0, np.intp), np.zeros(1), np.empty((1, 2)),
               np.zeros(1, bool))  # fmt: skip
    _WARM.append(True)


def get(name: str) -> Callable[..., Any]:
    """The compiled kernel `name` (compiled, or loaded from the disk cache, on first use)."""
    kernel = _COMPILED.get(name)
    if kernel is None:
        import numba

        kernel = numba.njit(
            cache=True, nogil=True, boundscheck=False, fastmath=_FASTMATH.get(name, False)
        )(_PLAIN[name])
        _COMPILED[name] = kernel
    return kernel
