"""Numba kernels of local scan matching: the correlative search and its sub-cell refinement.

Both score a scan (points in the robot frame) against a submap's *match field*: per cell,
``exp(-d^2 / (2 sigma^2))`` with ``d`` the distance to the nearest occupied cell, stored as a
:class:`~mbotd.slam.distance.LikelihoodField`'s padded float32 array (one-cell border of 0).

* :func:`correlative_search`: Olson's exhaustive search ("Real-time correlative scan
  matching", ICRA 2009) over a window of whole-cell translations and fixed angle steps around
  a seed; each point reads its nearest cell. The score is the mean field value times a
  Gaussian prior on the offset from the seed, so flat directions (a corridor) keep the seed.
* :func:`refine`: Levenberg-Marquardt (Gauss-Newton with adaptive damping) on the
  bicubically interpolated field, from the search's best pose, minimising
  ``mean((1 - f)^2)`` plus weak quadratic pulls to a target pose; a step that does not lower
  the cost is refused and the damping raised, and a fixed cap on iterations makes the work,
  and the result, independent of anything but the inputs.

They share the field sampler, so they live in one file (Numba's cache watches only the file
a kernel is compiled from).
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from mbotd.slam._nb import kernel

F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]


@kernel
def _bicubic(padded: F32, u: float, v: float) -> tuple[float, float, float]:
    """Field value and its gradient (per cell) at continuous cell coordinates (u, v) of the
    unpadded grid (cell centres at whole numbers), by Catmull-Rom bicubic interpolation of
    the 4 x 4 neighbouring samples; samples beyond the padded array count as 0.

    Bilinear interpolation cannot place a ridge between two samples (a wall face on a cell
    border gives two equal samples and a flat top between them, along which a scan slides
    by half a cell); the cubic peaks between them, where the wall is.
    """
    h, w = padded.shape
    x = u + 1.0
    y = v + 1.0
    i0 = int(math.floor(x))
    j0 = int(math.floor(y))
    if i0 < -1 or j0 < -1 or i0 > w or j0 > h:
        return 0.0, 0.0, 0.0
    tx = x - i0
    ty = y - j0
    t2 = tx * tx
    t3 = t2 * tx
    wx0 = 0.5 * (-t3 + 2.0 * t2 - tx)
    wx1 = 0.5 * (3.0 * t3 - 5.0 * t2 + 2.0)
    wx2 = 0.5 * (-3.0 * t3 + 4.0 * t2 + tx)
    wx3 = 0.5 * (t3 - t2)
    dx0 = 0.5 * (-3.0 * t2 + 4.0 * tx - 1.0)
    dx1 = 0.5 * (9.0 * t2 - 10.0 * tx)
    dx2 = 0.5 * (-9.0 * t2 + 8.0 * tx + 1.0)
    dx3 = 0.5 * (3.0 * t2 - 2.0 * tx)
    s2 = ty * ty
    s3 = s2 * ty
    wy0 = 0.5 * (-s3 + 2.0 * s2 - ty)
    wy1 = 0.5 * (3.0 * s3 - 5.0 * s2 + 2.0)
    wy2 = 0.5 * (-3.0 * s3 + 4.0 * s2 + ty)
    wy3 = 0.5 * (s3 - s2)
    dy0 = 0.5 * (-3.0 * s2 + 4.0 * ty - 1.0)
    dy1 = 0.5 * (9.0 * s2 - 10.0 * ty)
    dy2 = 0.5 * (-9.0 * s2 + 8.0 * ty + 1.0)
    dy3 = 0.5 * (3.0 * s2 - 2.0 * ty)
    val = 0.0
    gx = 0.0
    gy = 0.0
    inside = i0 >= 1 and j0 >= 1 and i0 + 2 < w and j0 + 2 < h
    for r in range(4):
        jj = j0 - 1 + r
        if r == 0:
            wy = wy0
            dy = dy0
        elif r == 1:
            wy = wy1
            dy = dy1
        elif r == 2:
            wy = wy2
            dy = dy2
        else:
            wy = wy3
            dy = dy3
        if not inside and (jj < 0 or jj >= h):
            continue
        rv = 0.0
        rd = 0.0
        for c in range(4):
            ii = i0 - 1 + c
            if not inside and (ii < 0 or ii >= w):
                continue
            f = padded[jj, ii]
            if c == 0:
                rv += wx0 * f
                rd += dx0 * f
            elif c == 1:
                rv += wx1 * f
                rd += dx1 * f
            elif c == 2:
                rv += wx2 * f
                rd += dx2 * f
            else:
                rv += wx3 * f
                rd += dx3 * f
        val += wy * rv
        gx += wy * rd
        gy += dy * rv
    return val, gx, gy


@kernel
def correlative_search(padded: F32, origin_x: float, origin_y: float, resolution: float,
                       px: F64, py: F64, x0: float, y0: float, th0: float, n_lin: int,
                       n_ang: int, ang_step: float, sigma_lin: float, sigma_ang: float,
                       out: F64) -> None:
    """Best pose over the window ``x0 + i res, y0 + j res, th0 + k ang_step`` (|i|, |j| <=
    n_lin, |k| <= n_ang). ``out`` = (x, y, theta, mean field value, prior-weighted score).

    Ties keep the first candidate in loop order (angle, then y, then x), so the result is
    a pure function of the inputs.
    """
    n = px.shape[0]
    h, w = padded.shape
    side = 2 * n_lin + 1
    acc = np.zeros(side * side, dtype=np.float64)
    ix = np.empty(n, dtype=np.int64)
    iy = np.empty(n, dtype=np.int64)
    inv = 1.0 / resolution
    best = -1.0
    best_raw = 0.0
    bx = x0
    by = y0
    bth = th0
    for k in range(-n_ang, n_ang + 1):
        th = th0 + k * ang_step
        c = math.cos(th)
        s = math.sin(th)
        for p in range(n):
            wx = x0 + c * px[p] - s * py[p]
            wy = y0 + s * px[p] + c * py[p]
            # nearest cell, in padded indices
            ix[p] = int(math.floor((wx - origin_x) * inv)) + 1
            iy[p] = int(math.floor((wy - origin_y) * inv)) + 1
        acc[:] = 0.0
        for p in range(n):
            cx = ix[p]
            cy = iy[p]
            for j in range(-n_lin, n_lin + 1):
                yy = cy + j
                if yy < 0 or yy >= h:
                    continue
                row = (j + n_lin) * side
                for i in range(-n_lin, n_lin + 1):
                    xx = cx + i
                    if xx < 0 or xx >= w:
                        continue
                    acc[row + i + n_lin] += padded[yy, xx]
        ka = (k * ang_step) / sigma_ang
        for j in range(-n_lin, n_lin + 1):
            for i in range(-n_lin, n_lin + 1):
                raw = acc[(j + n_lin) * side + i + n_lin] / max(n, 1)
                dl = (i * i + j * j) * resolution * resolution / (sigma_lin * sigma_lin)
                sc = raw * math.exp(-0.5 * (dl + ka * ka))
                if sc > best:
                    best = sc
                    best_raw = raw
                    bx = x0 + i * resolution
                    by = y0 + j * resolution
                    bth = th
    out[0] = bx
    out[1] = by
    out[2] = bth
    out[3] = best_raw
    out[4] = best


_SQRT2 = math.sqrt(2.0)
_SQRT_FLOOR = 0.02
"""Floor of ``sqrt(1 - f)`` in its derivative (a point within ~1 mm of a wall's crest)."""


@kernel
def _cost(padded: F32, origin_x: float, origin_y: float, inv: float, px: F64, py: F64,
          x: float, y: float, th: float, tx: float, ty: float, tth: float, lam_t: float,
          lam_r: float, grad: F64, hess: F64, want: bool, ux: F64, uy: F64,
          sigma: float) -> float:
    """Cost at (x, y, th); with ``want`` also its gradient and Gauss-Newton Hessian (data
    part only in ``hess[9:18]``, unnormalised, for the covariance).

    The residual of a point is ``1 - f`` (``sigma`` = 0: the cost ``mean((1 - f)^2)``) or
    ``sqrt(1 - f)`` (``sigma`` > 0, the field's sigma in m: the cost ``mean(1 - f)``). Near a wall
    ``1 - f ~ d^2 / 2 sigma^2``, so the first is quartic in the point's distance ``d``: the
    points on their wall (d ~ 0) pull nothing and the few 1-2 sigma off (corners, a new
    wall's far face) decide the pose. The second is quadratic in ``d`` near the wall (least
    squares in distance, as the particle filter's Gaussian sensor model) and saturates beyond
    a few sigma (a Welsch-type robust kernel).

    ``ux``, ``uy`` (world frame, per point; 0 for none) are the tangents of the points that
    lie on a straight piece of their own scan: such a point is read at its position with
    the component along its tangent held where the target pose (``tx``, ``ty``, ``tth``)
    puts it, so sliding along its own wall changes neither its cost nor its gradient."""
    n = px.shape[0]
    c = math.cos(th)
    s = math.sin(th)
    ct = math.cos(tth)
    st = math.sin(tth)
    cost = 0.0
    if want:
        grad[:] = 0.0
        hess[:] = 0.0
    for p in range(n):
        qx = c * px[p] - s * py[p]
        qy = s * px[p] + c * py[p]
        wx = x + qx
        wy = y + qy
        tux = ux[p]
        tuy = uy[p]
        if tux != 0.0 or tuy != 0.0:
            # tangential coordinate relative to the target's placement of the point
            a = (wx - (tx + ct * px[p] - st * py[p])) * tux \
                + (wy - (ty + st * px[p] + ct * py[p])) * tuy
            wx -= a * tux
            wy -= a * tuy
        u = (wx - origin_x) * inv - 0.5
        v = (wy - origin_y) * inv - 0.5
        f, gu, gv = _bicubic(padded, u, v)
        if sigma > 0.0:
            e = max(1.0 - f, 0.0)
            r = math.sqrt(e)
            cost += e
            # d sqrt(1 - f) = -grad f / (2 r): near the crest both vanish (the ratio tends
            # to the wall normal / (sigma sqrt 2), the largest it is anywhere on a Gaussian
            # profile), so the Jacobian is capped there; the gradient r J = -grad f / 2
            # stays exact (0 where interpolation overshoots 1)
            dr = -0.5 * inv / max(r, _SQRT_FLOOR)
            rg = max(r, _SQRT_FLOOR) if f < 1.0 else 0.0
        else:
            r = 1.0 - f
            cost += r * r
            dr = -inv
            rg = r
        if want:
            # d r / d(x, y, th) = dr/df grad f . (I - u u^T) d(point)/d(pose), per metre
            gx = gu * dr
            gy = gv * dr
            if sigma > 0.0:
                cap = 1.0 / (sigma * _SQRT2)
                norm = math.hypot(gx, gy)
                if norm > cap:
                    k = cap / norm
                    gx *= k
                    gy *= k
                    rg /= k
            if tux != 0.0 or tuy != 0.0:
                gt = gx * tux + gy * tuy
                gx -= gt * tux
                gy -= gt * tuy
            j0 = gx
            j1 = gy
            j2 = gx * (-qy) + gy * qx
            grad[0] += j0 * rg
            grad[1] += j1 * rg
            grad[2] += j2 * rg
            hess[9] += j0 * j0
            hess[10] += j0 * j1
            hess[11] += j0 * j2
            hess[13] += j1 * j1
            hess[14] += j1 * j2
            hess[17] += j2 * j2
    nn = max(n, 1)
    dth = th - tth
    cost = cost / nn + lam_t * ((x - tx) ** 2 + (y - ty) ** 2) + lam_r * dth * dth
    if want:
        hess[12] = hess[10]
        hess[15] = hess[11]
        hess[16] = hess[14]
        for k in range(3):
            grad[k] /= nn
        grad[0] += lam_t * (x - tx)
        grad[1] += lam_t * (y - ty)
        grad[2] += lam_r * dth
        for k in range(9):
            hess[k] = hess[9 + k] / nn
        hess[0] += lam_t
        hess[4] += lam_t
        hess[8] += lam_r
    return cost


@kernel
def _solve3(a: F64, b: F64, out: F64) -> bool:
    """Solve the 3 x 3 system a (row-major, 9) x = b by Cramer's rule; False if singular."""
    det = (a[0] * (a[4] * a[8] - a[5] * a[7]) - a[1] * (a[3] * a[8] - a[5] * a[6])
           + a[2] * (a[3] * a[7] - a[4] * a[6]))
    if not (abs(det) > 1e-300):
        return False
    inv = 1.0 / det
    out[0] = inv * (b[0] * (a[4] * a[8] - a[5] * a[7]) - a[1] * (b[1] * a[8] - a[5] * b[2])
                    + a[2] * (b[1] * a[7] - a[4] * b[2]))
    out[1] = inv * (a[0] * (b[1] * a[8] - a[5] * b[2]) - b[0] * (a[3] * a[8] - a[5] * a[6])
                    + a[2] * (a[3] * b[2] - b[1] * a[6]))
    out[2] = inv * (a[0] * (a[4] * b[2] - b[1] * a[7]) - a[1] * (a[3] * b[2] - b[1] * a[6])
                    + b[0] * (a[3] * a[7] - a[4] * a[6]))
    return True


@kernel
def refine(padded: F32, origin_x: float, origin_y: float, resolution: float, px: F64,
           py: F64, x: float, y: float, th: float, tx: float, ty: float, tth: float,
           lam_t: float, lam_r: float, iterations: int, out: F64, tan_x: F64,
           tan_y: F64, prior_var_xy: float, prior_var_th: float, n_eff: float,
           sigma: float = 0.0) -> int:
    """Levenberg-Marquardt from (x, y, th); returns the iterations taken. ``out`` = (x, y, theta,
    mean field value, cost, then the 9 entries of the unnormalised data Hessian sum J^T J,
    then the mean squared residual). ``tan_x``, ``tan_y``: per point, the unit tangent (robot
    frame) of the straight piece of scan it lies on, 0 for none (see :func:`_cost`).

    With ``prior_var_xy`` (``prior_var_th``) > 0 the pull to the target's translation
    (heading) is the odometry's own Gaussian of that variance in the cost's units: the data
    term ``mean((1 - f)^2)`` stands for ``n_eff`` independent residuals of variance its value
    at the start, so the pull is ``mse0 / (n_eff var)`` (``lam_t``, ``lam_r`` otherwise)."""
    inv = 1.0 / resolution
    n = px.shape[0]
    ux = np.zeros(n, dtype=np.float64)
    uy = np.zeros(n, dtype=np.float64)
    ct = math.cos(tth)
    st = math.sin(tth)
    for p in range(n):
        ux[p] = ct * tan_x[p] - st * tan_y[p]
        uy[p] = st * tan_x[p] + ct * tan_y[p]
    grad = np.zeros(3, dtype=np.float64)
    hess = np.zeros(18, dtype=np.float64)
    step = np.zeros(3, dtype=np.float64)
    neg = np.zeros(3, dtype=np.float64)
    if (prior_var_xy > 0.0 or prior_var_th > 0.0) and n > 0:
        mse0 = _cost(padded, origin_x, origin_y, inv, px, py, x, y, th, tx, ty, tth, 0.0,
                     0.0, grad, hess, False, ux, uy, sigma)
        scale = max(mse0, 1e-4) / max(min(float(n), n_eff), 1.0)
        if prior_var_xy > 0.0:
            lam_t = scale / prior_var_xy
        if prior_var_th > 0.0:
            lam_r = scale / prior_var_th
    cost = _cost(padded, origin_x, origin_y, inv, px, py, x, y, th, tx, ty, tth, lam_t,
                 lam_r, grad, hess, True, ux, uy, sigma)
    it = 0
    mu = 1e-3
    damped = np.zeros(9, dtype=np.float64)
    while it < iterations:
        it += 1
        for k in range(3):
            neg[k] = -grad[k]
        for k in range(9):
            damped[k] = hess[k]
        for k in range(3):
            damped[4 * k] = hess[4 * k] * (1.0 + mu) + 1e-12
        if not _solve3(damped, neg, step):
            break
        nx = x + step[0]
        ny = y + step[1]
        nth = th + step[2]
        c2 = _cost(padded, origin_x, origin_y, inv, px, py, nx, ny, nth, tx, ty, tth, lam_t,
                   lam_r, grad, hess, False, ux, uy, sigma)
        if c2 < cost:
            x = nx
            y = ny
            th = nth
            cost = c2
            mu = max(mu / 3.0, 1e-7)
            cost = _cost(padded, origin_x, origin_y, inv, px, py, x, y, th, tx, ty, tth,
                         lam_t, lam_r, grad, hess, True, ux, uy, sigma)
            if abs(step[0]) < 1e-5 and abs(step[1]) < 1e-5 and abs(step[2]) < 1e-6:
                break
        else:
            mu *= 4.0
            if mu > 1e6:
                break
    # final statistics at the accepted pose
    _cost(padded, origin_x, origin_y, inv, px, py, x, y, th, tx, ty, tth, lam_t, lam_r, grad,
          hess, True, ux, uy, sigma)
    c = math.cos(th)
    s = math.sin(th)
    tot = 0.0
    sq = 0.0
    for p in range(n):
        wx = x + c * px[p] - s * py[p]
        wy = y + s * px[p] + c * py[p]
        if ux[p] != 0.0 or uy[p] != 0.0:
            a = (wx - (tx + ct * px[p] - st * py[p])) * ux[p] \
                + (wy - (ty + st * px[p] + ct * py[p])) * uy[p]
            wx -= a * ux[p]
            wy -= a * uy[p]
        f, _, _ = _bicubic(padded, (wx - origin_x) * inv - 0.5, (wy - origin_y) * inv - 0.5)
        tot += f
        sq += max(1.0 - f, 0.0) if sigma > 0.0 else (1.0 - f) * (1.0 - f)
    nn = max(n, 1)
    out[0] = x
    out[1] = y
    out[2] = th
    out[3] = tot / nn
    out[4] = cost
    for k in range(9):
        out[5 + k] = hess[9 + k]
    out[14] = sq / nn
    return it
