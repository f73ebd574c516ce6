"""The per-time Kalman filter of the state-space engine and its adjoint, as loops that numba compiles when it is there.

Why a per-time filter, compiled
-------------------------------
The blocked filter of :mod:`gmrgp._engine.statespace` keeps every operation a BLAS-3 product so that numpy's
per-call cost is paid once per block of about S / D times; its arithmetic is about 2.6 times what the model needs,
and its Python loop still costs as much as that arithmetic. Compiled, a filter step per distinct time can use the
structure the blocked one cannot: the transition is block-diagonal (one p × p chain φ_ℓ(λ_ℓ Δ) per component and
output) and the observation is of rank D with C non-zeros per row. Each step is then a few passes over the S × S
covariance with contiguous inner loops (about 65,000 multiply-adds per time with its adjoint, S = 54), and no
per-call cost at all. Without numba (or with ``GMRGP_NUMBA=0`` in the environment) the same functions are plain
Python: exact but slow, used by the tests on small problems only; the engine then runs the blocked numpy filter.

The state
---------
z = (A ⊗ I_p) x in the derivative-order-major layout s = k n_ch + ch, k = 0 … p − 1 the derivative order (p the
largest order of the kernels; a chain of lower order has zero rows and columns there) and ch = ℓ D + d the chain of
component ℓ and output d: the transition acts on each chain by the same φ_ℓ for every d, so a product with it is an
element-wise pass over the chains, and the observation of output d at time t is Σ_ℓ h_ℓ(t) z[0, ℓ D + d]. The state
keeps U = P − P∞ (P∞ = Σ̂_ℓ ⊗ P∞_ℓ, the stationary covariance, ℓ-free): U⁻ = Φ U Φᵀ needs no process noise.

One step, at time i (i = 0: U⁻ = 0, m⁻ = 0)::

    Z = Φ U,  U⁻ = Z Φᵀ,  m⁻ = Φ m
    B = H (P∞ + U⁻)  (D × S),  S_f = B Hᵀ + Σ_ε / m_i,  v = r̄_i − H m⁻
    Kᵀ = S_f⁻¹ B,  α = S_f⁻¹ v,  m = m⁻ + Bᵀ α,  U = U⁻ − Bᵀ Kᵀ
    log p += −½ vᵀ α − log det L_f − D/2 log 2π

The adjoint runs the steps backwards with Ū, m̄ (the adjoints of U and m after the step):
S̄ = Kᵀ Ū K − ½(β αᵀ + α βᵀ) + ½(α αᵀ − S_f⁻¹) with β = Kᵀ m̄; v̄ = β − α; B̄ = −2 Kᵀ Ū + α m̄ᵀ + S̄ H;
Ū⁻ = Ū + ½(Hᵀ B̄ + B̄ᵀ H); m̄⁻ = m̄ − Hᵀ v̄; Φ̄ = 2 Ū⁻ Z + m̄⁻ mᵀ (its chain blocks only, contracted with
∂φ_ℓ / ∂ log ℓ_ℓ); Ū ← Φᵀ Ū⁻ Φ, m̄ ← Φᵀ m̄⁻; and ∂ log p / ∂ log σ²_d = Σ_i S̄_i[d, d] σ²_d / m_i.
"""

from __future__ import annotations

import math
import os
import threading

import numpy as np

__all__ = ["ENV_VAR", "enabled", "filter_backward", "filter_forward", "kernels"]

#: the environment variable that turns the compiled filter off ("0", "false", "no" or "off"): the engine then runs
#: its blocked numpy filter, as without numba
ENV_VAR = "GMRGP_NUMBA"


def phi3(ph, e, transposed):
    """The nine entries of c = ph[:, :, e] (p = 3), or of its transpose, row by row."""
    if transposed:
        return (ph[0, 0, e], ph[1, 0, e], ph[2, 0, e], ph[0, 1, e], ph[1, 1, e], ph[2, 1, e],
                ph[0, 2, e], ph[1, 2, e], ph[2, 2, e])
    return (ph[0, 0, e], ph[0, 1, e], ph[0, 2, e], ph[1, 0, e], ph[1, 1, e], ph[1, 2, e],
            ph[2, 0, e], ph[2, 1, e], ph[2, 2, e])


def phi_rows(out, src, ph, transposed, out_t):
    """out[(q, ch), :] = Σ_k c[q, k] src[(k, ch), :] with c = ph[:, :, ℓ] (Φ src) or its transpose (Φᵀ src), ℓ the
    component of chain ch: rows of the same chain, contiguous (unrolled for p = 3, the Matérn 5/2 order). With
    ``out_t`` the result goes to out's transpose (written by columns: cheaper than a product and a transpose)."""
    p = ph.shape[0]
    n_ch = src.shape[0] // p
    n_d = n_ch // ph.shape[2]
    s_dim = src.shape[1]
    if p == 3 and out_t:
        for ch in range(n_ch):
            e = ch // n_d
            u0, u1, u2 = src[ch], src[n_ch + ch], src[2 * n_ch + ch]
            f00, f01, f02, f10, f11, f12, f20, f21, f22 = phi3(ph, e, transposed)
            for col in range(s_dim):
                a, b, c = u0[col], u1[col], u2[col]
                o = out[col]
                o[ch] = f00 * a + f01 * b + f02 * c
                o[n_ch + ch] = f10 * a + f11 * b + f12 * c
                o[2 * n_ch + ch] = f20 * a + f21 * b + f22 * c
        return
    if p == 3:
        for ch in range(n_ch):
            e = ch // n_d
            u0, u1, u2 = src[ch], src[n_ch + ch], src[2 * n_ch + ch]
            o0, o1, o2 = out[ch], out[n_ch + ch], out[2 * n_ch + ch]
            f00, f01, f02, f10, f11, f12, f20, f21, f22 = phi3(ph, e, transposed)
            for col in range(s_dim):
                a, b, c = u0[col], u1[col], u2[col]
                o0[col] = f00 * a + f01 * b + f02 * c
                o1[col] = f10 * a + f11 * b + f12 * c
                o2[col] = f20 * a + f21 * b + f22 * c
        return
    for q in range(p):
        for ch in range(n_ch):
            e = ch // n_d
            r = q * n_ch + ch
            if out_t:
                out[:, r] = 0.0
            else:
                out[r, :] = 0.0
            for k in range(p):
                f = ph[k, q, e] if transposed else ph[q, k, e]
                if f != 0.0:
                    u = src[k * n_ch + ch]
                    if out_t:
                        for col in range(s_dim):
                            out[col, r] += f * u[col]
                    else:
                        o = out[r]
                        for col in range(s_dim):
                            o[col] += f * u[col]


def phi_vec(out, src, ph, transposed):
    """The same for one vector (S,)."""
    p = ph.shape[0]
    n_ch = src.shape[0] // p
    n_d = n_ch // ph.shape[2]
    for q in range(p):
        for ch in range(n_ch):
            e = ch // n_d
            acc = 0.0
            for k in range(p):
                f = ph[k, q, e] if transposed else ph[q, k, e]
                acc += f * src[k * n_ch + ch]
            out[q * n_ch + ch] = acc


def pack(out, src):
    """The lower triangle of src (n, n) by rows into out (n (n + 1) / 2,)."""
    n = src.shape[0]
    o = 0
    for r in range(n):
        sr = src[r]
        for c in range(r + 1):
            out[o + c] = sr[c]
        o += r + 1


def unpack(out, src):
    """The symmetric (n, n) matrix whose lower triangle :func:`pack` wrote into src."""
    n = out.shape[0]
    o = 0
    for r in range(n):
        orow = out[r]
        for c in range(r + 1):
            val = src[o + c]
            orow[c] = val
            out[c, r] = val
        o += r + 1


def gain(b, kt, lf, alpha, w, v, um, pinf, mm, hc_i, rbar_i, noise_i):
    """B = H (P∞ + U⁻), S_f = B Hᵀ + noise = L_f L_fᵀ (in ``lf``), Kᵀ = S_f⁻¹ B, w = L_f⁻¹ v and α = S_f⁻¹ v with
    v = r̄ − H m⁻; returns (wᵀ w, log det L_f), or NaN when S_f is not positive definite."""
    n_d, s_dim = b.shape
    n_c = hc_i.shape[0]
    for d in range(n_d):
        br = b[d]
        br[:] = 0.0
        hm = 0.0
        for c in range(n_c):
            s = c * n_d + d
            h = hc_i[c]
            pr, ur = pinf[s], um[s]
            for col in range(s_dim):
                br[col] += h * (pr[col] + ur[col])
            hm += h * mm[s]
        v[d] = rbar_i[d] - hm
    for d1 in range(n_d):  # S_f, and its factor in place (lower)
        for d2 in range(d1 + 1):
            acc = 0.0
            for c in range(n_c):
                acc += hc_i[c] * b[d1, c * n_d + d2]
            lf[d1, d2] = acc
        lf[d1, d1] += noise_i[d1]
    for d1 in range(n_d):
        for d2 in range(d1 + 1):
            acc = lf[d1, d2]
            for e in range(d2):
                acc -= lf[d1, e] * lf[d2, e]
            if d1 == d2:
                if not acc > 0.0:
                    return math.nan, math.nan
                lf[d1, d1] = math.sqrt(acc)
            else:
                lf[d1, d2] = acc / lf[d2, d2]
        for d2 in range(d1 + 1, n_d):
            lf[d1, d2] = 0.0
    quad, logdet = 0.0, 0.0
    for d in range(n_d):  # L⁻¹ B and L⁻¹ v, then L⁻ᵀ of both
        kt[d, :] = b[d]
        acc = v[d]
        for e in range(d):
            f = lf[d, e]
            for col in range(s_dim):
                kt[d, col] -= f * kt[e, col]
            acc -= f * w[e]
        f = 1.0 / lf[d, d]
        for col in range(s_dim):
            kt[d, col] *= f
        w[d] = acc * f
        quad += w[d] * w[d]
        logdet += math.log(lf[d, d])
    for d in range(n_d - 1, -1, -1):
        acc = w[d]
        for e in range(d + 1, n_d):
            f = lf[e, d]
            for col in range(s_dim):
                kt[d, col] -= f * kt[e, col]
            acc -= f * alpha[e]
        f = 1.0 / lf[d, d]
        for col in range(s_dim):
            kt[d, col] *= f
        alpha[d] = acc * f
    return quad, logdet


def update(um, m, mm, b, kt, alpha):
    """m = m⁻ + Bᵀ α and U = U⁻ − Bᵀ Kᵀ, in place in U⁻ (``um``); the outputs three at a time."""
    n_d, s_dim = b.shape
    for r in range(s_dim):
        acc = mm[r]
        ur = um[r]
        d = 0
        while d + 3 <= n_d:
            f0, f1, f2 = b[d, r], b[d + 1, r], b[d + 2, r]
            k0, k1, k2 = kt[d], kt[d + 1], kt[d + 2]
            for col in range(s_dim):
                ur[col] -= f0 * k0[col] + f1 * k1[col] + f2 * k2[col]
            acc += f0 * alpha[d] + f1 * alpha[d + 1] + f2 * alpha[d + 2]
            d += 3
        while d < n_d:
            f = b[d, r]
            kr = kt[d]
            for col in range(s_dim):
                ur[col] -= f * kr[col]
            acc += f * alpha[d]
            d += 1
        m[r] = acc


def filter_forward(phi, hc, pinf, rbar, noise, u_tape, b_tape, kt_tape, l_tape, a_tape, m_tape, store):
    """The filter over all distinct times (module notes): returns (Σ_i vᵀ S_f⁻¹ v, Σ_i log det L_f).

    phi (T, p, p, C): φ_ℓ of the step into time i (row 0 unused); hc (T, C): h_ℓ(t_i); pinf (S, S);
    rbar (T, D): the mean residual at each time; noise (T, D): Σ_ε / m_i. With ``store`` the tapes of the adjoint
    are written at every i: U before the step, its lower triangle (T, S (S + 1) / 2), B and Kᵀ (T, D, S),
    L_f (T, D, D), α (T, D) and the mean before the step (T, S); without it only their first row is used, as
    scratch (and U is not packed).
    """
    n_t = phi.shape[0]
    n_d = rbar.shape[1]
    s_dim = pinf.shape[0]
    u = np.zeros((s_dim, s_dim))
    um = np.zeros((s_dim, s_dim))
    zt = np.zeros((s_dim, s_dim))
    m = np.zeros(s_dim)
    mm = np.zeros(s_dim)
    v = np.zeros(n_d)
    w = np.zeros(n_d)
    quad, logdet = 0.0, 0.0
    for i in range(n_t):
        j = i if store else 0
        m_tape[j, :] = m
        if i == 0:
            um[:, :] = 0.0
            mm[:] = 0.0
        else:
            if store:
                pack(u_tape[i], u)
            phi_rows(zt, u, phi[i], False, True)  # (Φ U)ᵀ = U Φᵀ (U is symmetric)
            phi_rows(um, zt, phi[i], False, False)  # U⁻ = Φ U Φᵀ
            phi_vec(mm, m, phi[i], False)
        q, ld = gain(b_tape[j], kt_tape[j], l_tape[j], a_tape[j], w, v, um, pinf, mm, hc[i], rbar[i], noise[i])
        if not q == q:
            return math.nan, math.nan
        quad += q
        logdet += ld
        update(um, m, mm, b_tape[j], kt_tape[j], a_tape[j])
        u, um = um, u
    return quad, logdet


def innovation_adjoint(sbar, ku, beta, ubar, mbar, kt, lf, alpha, linv):
    """Kᵀ Ū (D × S, in ``ku``), β = Kᵀ m̄ and S̄ = Kᵀ Ū K − ½(β αᵀ + α βᵀ) + ½(α αᵀ − S_f⁻¹)."""
    n_d, s_dim = kt.shape
    for d in range(n_d):  # L⁻¹
        for e in range(n_d):
            linv[d, e] = 0.0
        linv[d, d] = 1.0 / lf[d, d]
        for e in range(d):
            acc = 0.0
            for g in range(e, d):
                acc += lf[d, g] * linv[g, e]
            linv[d, e] = -acc / lf[d, d]
    for r in range(s_dim):  # Kᵀ Ū by rows of Ū (symmetric): sums over contiguous rows
        ubr = ubar[r]
        for d in range(n_d):
            kr = kt[d]
            acc = 0.0
            for col in range(s_dim):
                acc += ubr[col] * kr[col]
            ku[d, r] = acc
    for d in range(n_d):
        acc = 0.0
        for col in range(s_dim):
            acc += kt[d, col] * mbar[col]
        beta[d] = acc
    for d1 in range(n_d):
        for d2 in range(n_d):
            acc = 0.0
            for col in range(s_dim):
                acc += ku[d1, col] * kt[d2, col]
            sinv = 0.0
            for g in range(max(d1, d2), n_d):
                sinv += linv[g, d1] * linv[g, d2]
            sbar[d1, d2] = (acc - 0.5 * (beta[d1] * alpha[d2] + alpha[d1] * beta[d2])
                            + 0.5 * (alpha[d1] * alpha[d2] - sinv))


def observation_adjoint(ubar, mbar, bbar, ku, sbar, beta, alpha, hc_i):
    """B̄ = −2 Kᵀ Ū + α m̄ᵀ + S̄ H, then Ū⁻ = Ū + ½(Hᵀ B̄ + B̄ᵀ H) and m̄⁻ = m̄ − Hᵀ v̄ in place."""
    n_d, s_dim = bbar.shape
    n_c = hc_i.shape[0]
    for d in range(n_d):
        bbr = bbar[d]
        kur = ku[d]
        f = alpha[d]
        for col in range(s_dim):
            bbr[col] = f * mbar[col] - 2.0 * kur[col]
        for c in range(n_c):
            h = hc_i[c]
            for d2 in range(n_d):
                bbr[c * n_d + d2] += sbar[d, d2] * h
    for c in range(n_c):
        h = hc_i[c]
        for d in range(n_d):
            s = c * n_d + d
            f = 0.5 * h
            bbr = bbar[d]
            umr = ubar[s]
            for col in range(s_dim):
                umr[col] += f * bbr[col]
            for row in range(s_dim):
                ubar[row, s] += f * bbr[row]
            mbar[s] -= h * (beta[d] - alpha[d])


def transition_adjoint(yt, uf, mbar, mprev, dphi_i, n_d):
    """⟨Φ̄, ∂Φ / ∂ log ℓ_ℓ⟩ for every ℓ, (C,) in a new array: Φ̄'s chain blocks 2 Ū⁻ Φ U + m̄⁻ mᵀ, from ``yt`` = Ū⁻ Φ
    and ``uf`` = U (symmetric: its rows are its columns); the p × p sums of a chain in one pass."""
    p, n_c = dphi_i.shape[0], dphi_i.shape[2]
    n_ch = n_c * n_d
    s_dim = yt.shape[1]
    out = np.zeros(n_c)
    acc = np.zeros((p, p))
    for ch in range(n_ch):
        c = ch // n_d
        if p == 3:
            y0, y1, y2 = yt[ch], yt[n_ch + ch], yt[2 * n_ch + ch]
            u0, u1, u2 = uf[ch], uf[n_ch + ch], uf[2 * n_ch + ch]
            a00 = a01 = a02 = a10 = a11 = a12 = a20 = a21 = a22 = 0.0
            for col in range(s_dim):
                e0, e1, e2 = u0[col], u1[col], u2[col]
                a00 += y0[col] * e0
                a01 += y0[col] * e1
                a02 += y0[col] * e2
                a10 += y1[col] * e0
                a11 += y1[col] * e1
                a12 += y1[col] * e2
                a20 += y2[col] * e0
                a21 += y2[col] * e1
                a22 += y2[col] * e2
            acc[0, 0], acc[0, 1], acc[0, 2] = a00, a01, a02
            acc[1, 0], acc[1, 1], acc[1, 2] = a10, a11, a12
            acc[2, 0], acc[2, 1], acc[2, 2] = a20, a21, a22
        else:
            for q in range(p):
                for k in range(p):
                    t = 0.0
                    for col in range(s_dim):
                        t += yt[q * n_ch + ch, col] * uf[k * n_ch + ch, col]
                    acc[q, k] = t
        for q in range(p):
            for k in range(p):
                out[c] += dphi_i[q, k, c] * (2.0 * acc[q, k] + mbar[q * n_ch + ch] * mprev[k * n_ch + ch])
    return out


def filter_backward(phi, dphi, hc, u_tape, b_tape, kt_tape, l_tape, a_tape, m_tape, ls_grad, noise_bar):
    """The adjoint of :func:`filter_forward` (module notes), from its tapes: adds ∂ log p / ∂ log ℓ_ℓ to ``ls_grad``
    (C,) and writes S̄_i's diagonal to ``noise_bar`` (T, D). dphi (T, p, p, C): ∂φ_ℓ / ∂ log ℓ_ℓ of each step."""
    n_t = phi.shape[0]
    n_d, s_dim = b_tape.shape[1], b_tape.shape[2]
    ubar = np.zeros((s_dim, s_dim))
    yt = np.zeros((s_dim, s_dim))
    uf = np.zeros((s_dim, s_dim))
    mbar = np.zeros(s_dim)
    mbm = np.zeros(s_dim)
    ku = np.zeros((n_d, s_dim))
    bbar = np.zeros((n_d, s_dim))
    linv = np.zeros((n_d, n_d))
    sbar = np.zeros((n_d, n_d))
    beta = np.zeros(n_d)
    for i in range(n_t - 1, -1, -1):
        innovation_adjoint(sbar, ku, beta, ubar, mbar, kt_tape[i], l_tape[i], a_tape[i], linv)
        for d in range(n_d):
            noise_bar[i, d] = sbar[d, d]
        observation_adjoint(ubar, mbar, bbar, ku, sbar, beta, a_tape[i], hc[i])  # Ū⁻, m̄⁻ in place
        if i == 0:
            break
        phi_rows(yt, ubar, phi[i], True, True)  # (Φᵀ Ū⁻)ᵀ = Ū⁻ Φ (Ū⁻ is symmetric)
        unpack(uf, u_tape[i])
        ls_grad += transition_adjoint(yt, uf, mbar, m_tape[i], dphi[i], n_d)
        phi_rows(ubar, yt, phi[i], True, False)  # Ū = Φᵀ Ū⁻ Φ
        phi_vec(mbm, mbar, phi[i], True)
        mbar[:] = mbm


_HELPERS = ("phi3", "phi_rows", "phi_vec", "pack", "unpack", "gain", "update", "innovation_adjoint",
            "observation_adjoint", "transition_adjoint")
_STATE: dict = {}
_LOCK = threading.Lock()


def enabled() -> bool:
    """True when the compiled filter runs: numba imports and ``GMRGP_NUMBA`` does not turn it off."""
    if os.environ.get(ENV_VAR, "").strip().lower() in ("0", "false", "no", "off"):
        return False
    return _jitted() is not None


def _jitted():
    """The two functions compiled by numba (cached on disk, so a process pays the compile once per machine), or
    None without numba."""
    with _LOCK:
        if "jit" in _STATE:
            return _STATE["jit"]
        try:
            import numba
        except ImportError:
            _STATE["jit"] = None
        else:
            opts = {"nogil": True, "cache": True, "error_model": "numpy",
                    "fastmath": {"contract", "reassoc", "nsz", "arcp"}}  # FMA and vectorised sums; NaN kept
            space = globals()
            for name in _HELPERS:  # the kernels call them by their global names: compiled, they call compiled ones
                space[name] = numba.njit(**opts)(space[name])
            _STATE["jit"] = (numba.njit(**opts)(filter_forward), numba.njit(**opts)(filter_backward))
        return _STATE["jit"]


def kernels(compiled: bool = True):
    """(forward, backward): numba's compiled functions when ``compiled`` and :func:`enabled`, else the plain Python
    ones (the same arithmetic; slow, for tests on small problems)."""
    if compiled and enabled():
        return _jitted()
    return filter_forward, filter_backward
