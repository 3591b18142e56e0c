"""The colour detector's per-pixel loops (:mod:`localization.vision`), compiled by Numba.

Why compiled: the coarse pass and the blob measures touch a few thousand pixels an image, and
written as numpy and OpenCV calls they were ~40 calls a pair whose fixed cost (1-15 us each)
was most of the detector's time. Each kernel is one loop over the pixels doing the exact
integer logic of the code it replaced, or its floating-point operations in the same order
(no ``fastmath``: nothing is reordered or fused), so the detections are the same to the bit.

Compiled on first use and cached beside this file (``cache=True``): a fresh install compiles
once (about 10 s on a 2-core machine); later processes load the machine code.
"""
from __future__ import annotations

import math

import numba
import numpy as np


def _jit(fn):
    """``numba.njit``, cached on disk where Numba can write a cache for the module (not when
    it is imported from a zip, e.g. a wheel on ``sys.path``: then compiled in each process)."""
    try:
        return numba.njit(cache=True, nogil=True)(fn)
    except RuntimeError:  # "cannot cache function ...: no locator available"
        return numba.njit(nogil=True)(fn)


@_jit
def _cell(img, y, x, bits, shift):
    """Look-up table index of pixel ``(y, x)``: ``(r >> s) << 2b | (g >> s) << b | b >> s``."""
    return (((np.int64(img[y, x, 0]) >> shift) << (2 * bits))
            | ((np.int64(img[y, x, 1]) >> shift) << bits) | (np.int64(img[y, x, 2]) >> shift))


@_jit
def _extend(box, k, cx, cy):
    """Grow class ``k``'s box (``-1`` while empty) to the sample ``(cx, cy)``; samples come
    row by row, so the first has the smallest y and the latest the largest."""
    if box[k, 0] < 0:
        box[k, 0], box[k, 1], box[k, 2], box[k, 3] = cx, cy, cx, cy
    else:
        box[k, 0] = min(box[k, 0], cx)
        box[k, 2] = max(box[k, 2], cx)
        box[k, 3] = cy


@_jit
def coarse_boxes(img, lut, bits, y0, y1, want, has_square):
    """Per class, the bounding box in coarse coordinates (every 2nd pixel of every 2nd row
    from row ``y0`` to ``y1``, exclusive; coarse ``y`` counts from row 0) of the samples of
    that class; where a class's samples are scattered (box area > 4 samples + 16), of those
    of them alone that lie in a 2x2 full-resolution square of their class.

    Args:
        img: ``(H, W, 3)`` uint8 RGB, C-contiguous.
        lut: the palette's class table (``Palette.lut``); bits: its bits per channel.
        y0, y1: the rows searched (``y0`` even).
        want: ``(K + 1,)`` bool, the classes ``k + 1`` to look for.
        has_square: ``(512,)`` bool: which 3x3 neighbourhood patterns (bit ``i``: neighbour
            ``i`` in row-major order is of the class) hold a 2x2 square with the centre.

    Returns:
        ``(K + 1, 4)`` int64 ``(x0, y0, x1, y1)`` (inclusive), -1 where a class has none.
        A neighbour outside the image is read at its flat index clipped to the image (that
        can keep a sample, never drop one whose square lies inside the image).
    """
    H, W = img.shape[0], img.shape[1]
    shift = 8 - bits
    k_n = want.shape[0]
    count = np.zeros(k_n, np.int64)
    box = np.full((k_n, 4), -1, np.int64)
    n_max = ((y1 - y0 + 1) // 2) * ((W + 1) // 2)
    sx = np.empty(n_max, np.int32)
    sy = np.empty(n_max, np.int32)
    sk = np.empty(n_max, np.uint8)
    n = 0
    for y in range(y0, y1, 2):
        for x in range(0, W, 2):
            k = lut[_cell(img, y, x, bits, shift)]
            if k == 0 or k >= k_n or not want[k]:
                continue
            cx, cy = x // 2, y // 2
            _extend(box, k, cx, cy)
            count[k] += 1
            sx[n], sy[n], sk[n] = cx, cy, k
            n += 1
    sparse = np.zeros(k_n, np.bool_)
    for k in range(1, k_n):
        area = (box[k, 2] - box[k, 0] + 1) * (box[k, 3] - box[k, 1] + 1)
        if count[k] and area > 4 * count[k] + 16:  # far sparser than a disc
            sparse[k] = True
            box[k, :] = -1
    if not sparse.any():
        return box
    last = H * W - 1
    for i in range(n):
        k = sk[i]
        if not sparse[k]:
            continue
        at = sx[i] * 2 + sy[i] * 2 * W
        pattern, bit = 0, 0
        for dy in (-1, 0, 1):
            for dx in (-1, 0, 1):
                j = min(max(at + dy * W + dx, 0), last)
                if lut[_cell(img, j // W, j % W, bits, shift)] == k:
                    pattern |= 1 << bit
                bit += 1
        if has_square[pattern]:
            _extend(box, k, sx[i], sy[i])
    return box


@_jit
def _root(parent, a):
    while parent[a] != a:
        parent[a] = parent[parent[a]]  # path halving
        a = parent[a]
    return a


@_jit
def class_components(crop, lut, core, bits, k1):
    """The blobs of class ``k1`` in an RGB uint8 ``crop (h, w, 3)`` (any strides): its pixels of
    that class with their enclosed holes filled (specular highlights: the background pixels
    that no 4-connected path of background joins to the crop's border, what ``cv2.floodFill``
    from outside leaves), then split into 8-connected components, numbered from 1 in the
    order ``cv2.connectedComponentsWithStats`` gives them (its scan goes by 2x2 blocks, and
    numbers the components by the first block, in raster order, that holds one of their
    pixels: one component at most per block, in 8-connectivity).

    Returns:
        labels: ``(h, w)`` int32, 0 outside the blobs.
        stats: ``(n, 5)`` int64 per component ``(x, y, width, height, area)`` (as
            ``cv2.connectedComponentsWithStats``, without the background's row).
        moments: ``(n, 6)`` float64 ``(m00, m10, m01, mu20, mu11, mu02)`` of each component's
            mask in its bounding box's frame, as ``cv2.moments(mask, binaryImage=True)``
            gives them (raw moments exact; central ones ``m20 - m10 (m10 / m00)`` etc.).
        strong: ``(n,)`` int64, the component's pixels that are strong members of their class
            (``core``, the palette's core table; filled holes are looked up like any pixel).
    """
    h, w = crop.shape[0], crop.shape[1]
    shift = 8 - bits
    blob = np.zeros((h, w), np.bool_)
    strong_px = np.empty((h, w), np.bool_)
    for y in range(h):
        for x in range(w):
            c = _cell(crop, y, x, bits, shift)
            blob[y, x] = lut[c] == k1
            strong_px[y, x] = core[c]
    # Fill the holes: flood the background from the border (4-connected), keep the rest.
    outside = np.zeros((h, w), np.bool_)
    stack = np.empty(h * w, np.int64)
    top = 0
    for y in range(h):
        for x in range(w):
            if (y == 0 or x == 0 or y == h - 1 or x == w - 1) and not blob[y, x]:
                outside[y, x] = True
                stack[top] = y * w + x
                top += 1
    while top:
        top -= 1
        y, x = stack[top] // w, stack[top] % w
        for yy, xx in ((y - 1, x), (y + 1, x), (y, x - 1), (y, x + 1)):
            if 0 <= yy < h and 0 <= xx < w and not blob[yy, xx] and not outside[yy, xx]:
                outside[yy, xx] = True
                stack[top] = yy * w + xx
                top += 1
    # Label: one raster pass with union-find over the four neighbours already seen.
    labels = np.zeros((h, w), np.int32)
    parent = np.empty(h * w + 1, np.int32)
    n_prov = 0
    for y in range(h):
        for x in range(w):
            if outside[y, x]:
                continue
            best = 0
            for yy, xx in ((y - 1, x - 1), (y - 1, x), (y - 1, x + 1), (y, x - 1)):
                if 0 <= yy and 0 <= xx < w and labels[yy, xx]:
                    r = _root(parent, labels[yy, xx])
                    if best == 0:
                        best = r
                    elif r != best:
                        lo, hi = min(r, best), max(r, best)
                        parent[hi] = lo
                        best = lo
            if best == 0:
                n_prov += 1
                parent[n_prov] = n_prov
                best = n_prov
            labels[y, x] = best
    final = np.zeros(n_prov + 1, np.int32)  # provisional label -> component (from 1)
    n = 0
    for a in range(1, n_prov + 1):
        r = _root(parent, a)
        if r == a:
            n += 1
            final[a] = n
        else:
            final[a] = final[r]  # r < a: numbered already
    # OpenCV's numbering: by the first 2x2 block (in raster order) holding a pixel.
    first = np.full(n, h * w, np.int64)
    bw = (w + 1) // 2
    for y in range(h):
        for x in range(w):
            if labels[y, x]:
                i = final[labels[y, x]] - 1
                first[i] = min(first[i], (y // 2) * bw + x // 2)
    at_block = np.full(((h + 1) // 2) * bw, -1, np.int32)  # the blocks' keys are distinct
    for i in range(n):
        at_block[first[i]] = i
    rank = np.empty(n, np.int32)
    j = 0
    for i in at_block:
        if i >= 0:
            rank[i] = j
            j += 1
    for a in range(1, n_prov + 1):
        final[a] = rank[final[a] - 1] + 1
    stats = np.zeros((n, 5), np.int64)
    sums = np.zeros((n, 6), np.int64)  # n, sx, sy, sxx, sxy, syy (crop frame)
    strong = np.zeros(n, np.int64)
    x_min = np.full(n, w, np.int64)
    y_min = np.full(n, h, np.int64)
    x_max = np.full(n, -1, np.int64)
    y_max = np.full(n, -1, np.int64)
    for y in range(h):
        for x in range(w):
            a = labels[y, x]
            if a == 0:
                continue
            i = final[a] - 1
            labels[y, x] = i + 1
            x_min[i], x_max[i] = min(x_min[i], x), max(x_max[i], x)
            y_min[i], y_max[i] = min(y_min[i], y), max(y_max[i], y)
            sums[i, 0] += 1
            sums[i, 1] += x
            sums[i, 2] += y
            sums[i, 3] += x * x
            sums[i, 4] += x * y
            sums[i, 5] += y * y
            strong[i] += strong_px[y, x]
    moments = np.empty((n, 6), np.float64)
    for i in range(n):
        bx, by = x_min[i], y_min[i]
        stats[i, 0], stats[i, 1] = bx, by
        stats[i, 2], stats[i, 3] = x_max[i] - bx + 1, y_max[i] - by + 1
        c, sx, sy = sums[i, 0], sums[i, 1], sums[i, 2]
        sxx, sxy, syy = sums[i, 3], sums[i, 4], sums[i, 5]
        stats[i, 4] = c
        # The raw moments in the bounding box's frame, exact in integers.
        m10, m01 = sx - bx * c, sy - by * c
        m20 = sxx - 2 * bx * sx + bx * bx * c
        m11 = sxy - by * sx - bx * sy + bx * by * c
        m02 = syy - 2 * by * sy + by * by * c
        inv = 1.0 / c
        cx, cy = m10 * inv, m01 * inv
        moments[i, 0], moments[i, 1], moments[i, 2] = c, m10, m01
        moments[i, 3] = m20 - m10 * cx
        moments[i, 4] = m11 - m10 * cy
        moments[i, 5] = m02 - m01 * cy
    return labels, stats, moments, strong


@_jit
def ellipse_iou(mask, area, cx, cy, cxx, cxy, cyy, r):
    """IoU of a blob's bool ``mask (h, w)`` (``area`` pixels) with the ellipse of its
    moments, ``{p: (p - c)^T C^-1 (p - c) <= 4}`` (centre ``(cx, cy)`` in the mask's frame,
    ``C = [[cxx, cxy], [cxy, cyy]]``), over the grid that holds both (the ellipse within
    ``r`` px of the centre)."""
    h, w = mask.shape
    x0, y0 = min(int(math.floor(cx - r)), 0), min(int(math.floor(cy - r)), 0)
    x1, y1 = max(int(math.ceil(cx + r)) + 1, w), max(int(math.ceil(cy + r)) + 1, h)
    det = cxx * cyy - cxy * cxy
    lim, c2 = 4.0 * det, 2 * cxy
    inside = inter = 0
    for gy in range(y0, y1):
        dy = gy - cy
        cdd = cxx * dy * dy
        for gx in range(x0, x1):
            dx = gx - cx
            if cyy * dx * dx - c2 * dx * dy + cdd <= lim:
                inside += 1
                if 0 <= gy < h and 0 <= gx < w and mask[gy, gx]:
                    inter += 1
    union = inside + area - inter
    return inter / union if union else 0.0


@_jit
def coverage_frame(image, x, y, w, h, mask, x0, y0, x1, y1):
    """What :func:`.soft_centroid` needs of a blob before its coverage image: ``(inner, n,
    C, B)``, the interior ``inner (h, w)`` bool (the blob ``mask (h, w)`` at ``(x, y)`` eroded
    by 3x3, zeros outside: ``cv2.erode``) and its pixel count, its mean colour ``C (3,)``
    (``cv2.mean``: integer sums times ``1 / count``) and the background ``B (3,)``, the mean of
    the outermost pixels of the crop ``image[y0:y1, x0:x1]`` (``cv2.sumElems`` of the crop
    less its inner part, over their count)."""
    inner = np.zeros((h, w), np.bool_)
    n_in = 0
    c = np.zeros(3)
    b = np.zeros(3)
    s = np.zeros(3, np.int64)
    for i in range(1, h - 1):
        for j in range(1, w - 1):
            if (mask[i - 1, j - 1] and mask[i - 1, j] and mask[i - 1, j + 1] and mask[i, j - 1]
                    and mask[i, j] and mask[i, j + 1] and mask[i + 1, j - 1]
                    and mask[i + 1, j] and mask[i + 1, j + 1]):
                inner[i, j] = True
                n_in += 1
                for q in range(3):
                    s[q] += image[y + i, x + j, q]
    if n_in:
        inv = 1.0 / n_in
        for q in range(3):
            c[q] = s[q] * inv
    ch, cw = y1 - y0, x1 - x0
    if ch >= 3 and cw >= 3:
        frame = np.zeros(3, np.int64)
        for i in range(y0, y1):
            edge_row = i == y0 or i == y1 - 1
            for j in range(x0, x1):
                if edge_row or j == x0 or j == x1 - 1:
                    for q in range(3):
                        frame[q] += image[i, j, q]
        n = ch * cw - (ch - 2) * (cw - 2)
        for q in range(3):
            b[q] = frame[q] / n
    return inner, n_in, c, b


@_jit
def coverage_moments(alpha, inner, iy, ix):
    """``(m00, m10, m01)`` of the uint8 coverage image ``alpha`` with the blob's interior
    ``inner`` (at row ``iy``, column ``ix`` of it) counted as 255, as ``cv2.moments`` gives
    them (integer sums)."""
    h, w = inner.shape
    m00 = m10 = m01 = 0
    for i in range(alpha.shape[0]):
        for j in range(alpha.shape[1]):
            mi, mj = i - iy, j - ix
            a = 255 if 0 <= mi < h and 0 <= mj < w and inner[mi, mj] else np.int64(alpha[i, j])
            m00 += a
            m10 += j * a
            m01 += i * a
    return float(m00), float(m10), float(m01)
