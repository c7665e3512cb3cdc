"""TMeasy-class tyre forces after G. Rill: steady-state combined slip, optional first-order relaxation.

Written from the published formulas (no code was copied):

- [R12] G. Rill, *Road Vehicle Dynamics: Fundamentals and Modeling*, CRC Press 2012, ch. 3 "Tire"
  (sections named below by title; equation numbers are not quoted because the book was not at hand).
- [R15] G. Rill, "An Engineer's Guess on Tyre Parameter made possible with TMeasy", 2015: the idea of
  guessing a tyre from load-normalized characteristics; the numbers themselves are Chrono's [Ch].
- [Ch] Constants only, read in Project Chrono `ChTMeasyTire.cpp`, `GuessTruck80Par` (the 2023 version
  for the force characteristics; the older 2017-22 version for the dynamic stiffnesses cx, cy, dx, dy,
  which the 2023 version no longer has).

Per wheel; x along the wheel heading in the track plane, y lateral, rD dynamic rolling radius, Ω spin
rate, vx, vy the contact-point velocity, vN a small speed that keeps standstill regular:

    sx = -(vx - rD Ω) / (rD |Ω| + vN)     sy = -vy / (rD |Ω| + vN)          [R12] longitudinal / lateral slip

Load dependence, q = min(Fz, pn_max) / pn, values X1 at pn and X2 at 2 pn ([R12] wheel-load influence):

    dF0, FM, FS:  X(Fz) = q (2 X1 - X2/2 - (X1 - X2/2) q)   (the parabola through 0, (pn, X1), (2pn, X2))
    sM, sS:       X(Fz) = X1 + (X2 - X1) (q - 1)

Friction ([R12] friction influence): FM, FS, sM, sS scale with μ/μ0 (`mu_scale`); dF0 does not.
pn_max = 3.5 pn caps the load fed to the characteristics so the parabolas are not extrapolated past
their crest [Ch]; the applied vertical force is not capped.

Combined slip ([R12] combined forces, generalized slip):

    ŝx = sMx/(sMx + sMy) + (FMx/dF0x) / (FMx/dF0x + FMy/dF0y)     ŝy: the same with x and y swapped
    sNx = sx/ŝx, sNy = sy/ŝy, s = √(sNx² + sNy²), cos φ = sNx/s, sin φ = sNy/s (φ = 45° at s = 0)
    dF0 = √((dF0x ŝx cos φ)² + (dF0y ŝy sin φ)²)     FM = √((FMx cos φ)² + (FMy sin φ)²)
    sM  = √((sMx cos φ / ŝx)² + (sMy sin φ / ŝy)²)    FS, sS like FM, sM

Generalized characteristic ([R12] longitudinal force characteristic, used for the combined force):

    0 ≤ s ≤ sM:   F = dF0 s / (1 + σ (σ + dF0 sM/FM - 2)),   σ = s / sM    (rational; maximum FM at sM)
    sM < s < sS:  F = FM - (FM - FS) σ² (3 - 2σ),            σ = (s - sM)/(sS - sM)   (cubic blend)
    s ≥ sS:       F = FS                                                    (full sliding)
    Fx = F cos φ, Fy = F sin φ;   fos = F/s (= dF0 at s = 0) is the secant used by the relaxation.

The slope at 0 along x is dF0x ŝx · (1/ŝx) = dF0x, and the maximum FMx lies at sx = sMx: the pure
curves are recovered on the axes. dF/dσ ∝ 1 - σ² and the denominator is ≥ (1 - σ)² for any dF0 > 0,
so F rises monotonically to FM at sM; no guard on dF0 is added (with dF0 sM/FM < 2, as on the HMMWV x
axis below Fz ≈ 0.4 pn, the curve is merely slightly convex at the origin).

Vertical force and radius ([R12] wheel load; dynamic rolling radius rD ≈ 2/3 r0 + 1/3 rS):
Fz = max(0, Cz δ + Dz δ') for deflection δ > 0 (linear Cz, no bottoming), rD = r0 - δ/3.
Rolling resistance ([R12] rolling resistance): My = -fR Fz rD tanh(Ω / omega_rr), from the tyre's own Fz.

Relaxation ([R12] first-order tyre dynamics, enhanced force dynamics). The tread deflection xe (stiffness
cx, damping dx) carries the force in series with the slip; with the steady force written fos·sNx:

    cx xe + dx xe' = -fos (vsx + xe') / (vta ŝx),   vsx = vx - rD Ω,  vta = rD |Ω| + vN
    →  xe' = a xe + b,  a = -vta ŝx cx / (vta ŝx dx + fos),  b = -fos vsx / (vta ŝx dx + fos)
    Fx = cx xe + dx xe'   (y alike: cy, dy, ŝy, vsy = vy);  steady state xe' = 0 gives Fx = fos sNx.

xe is advanced by implicit Euler over the step, frozen a, b: xe⁺ = (xe + dt b)/(1 - dt a). It is needed
at a 2 ms step: MuJoCo applies these forces explicitly, and the steady force acts on the wheel spin like
a damper of rate rD² dF0x/vta (small slip). Explicit stability needs rate·dt/I < 2, i.e. (I = 7.3 kg m²,
dF0x = 87 kN at pn, rD = 0.47 m) vta ≳ 2.6 m/s: below jogging speed the steady model chatters. In the relaxed model
the damper fos/(vta ŝx) is in series with dx, so the rate is bounded by rD² dx (dt·rate/I ≈ 0.09), and
cx gives an 80 rad/s spin mode (ω dt = 0.16); at standstill the tread spring holds the wheel.
Off the ground (Fz ≤ 0) forces are zero and xe, ye reset to 0.

Parameters: `guess_truck80` follows GuessTruck80Par [Ch]; the class defaults are the digest's JSON set
(load index 108 → 9810 N; `hmmwv_tmeasy("json")`). The sliding values sxs, fxs, sys, fys are not in the
digest and are derived exactly as GuessTruck80Par does: sxs = 0.66667, fxs = 0.46183 pn / 0.42349·2pn,
sys = 1.0296, fys = 0.68276 pn / 0.65319·2pn. cx = 0.9 Cz, cy = 0.8 Cz, dx,y = ζ √(cx,y m), vN = 0.01 m/s.
"""

from __future__ import annotations

import math
from dataclasses import astuple, dataclass, fields

import numba
import numpy as np

Arr = np.ndarray
LBF = 4.4482216152605  # N per pound-force
G = 9.81  # Chrono's g for load index → force


def _truck80(
    tyre_load: float,
    width: float,
    section_height: float,
    rim_radius: float,
    tyre_mass: float,
    damping_ratio: float = 0.5,
    pressure_ratio: float = 1.0,
) -> dict[str, float]:
    pn = 0.5 * tyre_load * pressure_ratio**0.8
    cz = tyre_load / (0.16 * section_height)  # 16 % of the section height at the rated load
    cx, cy = 0.9 * cz, 0.8 * cz
    p2 = 2.0 * pn
    return {
        "pn": pn, "pn_max": 3.5 * pn, "cz": cz, "dz": 2.0 * damping_ratio * math.sqrt(cz * tyre_mass),
        "mu0": 0.8, "rr": 0.015, "r0": section_height + rim_radius, "width": width,
        "rim_radius": rim_radius, "mass": tyre_mass, "v_n": 0.01, "omega_rr": 0.5,
        "dfx0_pn": 17.7764 * pn, "dfx0_p2n": 14.5301 * p2, "fxm_pn": 0.89965 * pn, "fxm_p2n": 0.77751 * p2,
        "sxm_pn": 0.10811, "sxm_p2n": 0.12389, "fxs_pn": 0.46183 * pn, "fxs_p2n": 0.42349 * p2,
        "sxs_pn": 0.66667, "sxs_p2n": 0.66667,
        "dfy0_pn": 7.4013 * pn, "dfy0_p2n": 6.8505 * p2, "fym_pn": 0.75876 * pn, "fym_p2n": 0.72628 * p2,
        "sym_pn": 0.33167, "sym_p2n": 0.33216, "fys_pn": 0.68276 * pn, "fys_p2n": 0.65319 * p2,
        "sys_pn": 1.0296, "sys_p2n": 1.0296,
        "cx": cx, "cy": cy, "dx": damping_ratio * math.sqrt(cx * tyre_mass),
        "dy": damping_ratio * math.sqrt(cy * tyre_mass),
    }  # fmt: skip


HMMWV_INPUTS = {
    # JSON HMMWV_TMeasyTire: load index 108 → 1000 kg; r0 0.4699, rim radius 0.2095, width 0.3175 m.
    "json": {"tyre_load": 1000.0 * G, "width": 0.3175, "section_height": 0.4699 - 0.2095,
             "rim_radius": 0.2095, "tyre_mass": 37.6},
    # C++ HMMWV_TMeasyTire: 37 x 12.5 R16.5, 3850 lbf; section height (37 - 16.5)/2 in.
    "cpp": {"tyre_load": 3850.0 * LBF, "width": 12.5 * 0.0254, "section_height": 10.25 * 0.0254,
            "rim_radius": 8.25 * 0.0254, "tyre_mass": 37.6},
}  # fmt: skip
_D = _truck80(**HMMWV_INPUTS["json"])


@dataclass(frozen=True)
class TMeasyParams:
    """One tyre (SI units; forces N, slips dimensionless). `_pn` / `_p2n`: value at pn / 2 pn.

    Defaults: the digest's JSON set (9810 N rated load, pn = 4905 N), equal to `hmmwv_tmeasy("json")`.
    """

    pn: float = _D["pn"]  # nominal load
    pn_max: float = _D["pn_max"]  # cap on Fz for the characteristics
    cz: float = _D["cz"]  # linear vertical stiffness, N/m
    dz: float = _D["dz"]  # vertical damping, N s/m
    mu0: float = _D["mu0"]  # friction the characteristics were measured at (mu_scale = mu / mu0)
    rr: float = _D["rr"]  # rolling-resistance coefficient fR
    r0: float = _D["r0"]  # unloaded radius, m
    width: float = _D["width"]
    rim_radius: float = _D["rim_radius"]
    mass: float = _D["mass"]  # tyre mass, kg
    v_n: float = _D["v_n"]  # numerical speed in the slip denominators, m/s
    omega_rr: float = _D["omega_rr"]  # tanh width of the rolling-resistance sign, rad/s
    dfx0_pn: float = _D["dfx0_pn"]
    dfx0_p2n: float = _D["dfx0_p2n"]
    fxm_pn: float = _D["fxm_pn"]
    fxm_p2n: float = _D["fxm_p2n"]
    sxm_pn: float = _D["sxm_pn"]
    sxm_p2n: float = _D["sxm_p2n"]
    fxs_pn: float = _D["fxs_pn"]
    fxs_p2n: float = _D["fxs_p2n"]
    sxs_pn: float = _D["sxs_pn"]
    sxs_p2n: float = _D["sxs_p2n"]
    dfy0_pn: float = _D["dfy0_pn"]
    dfy0_p2n: float = _D["dfy0_p2n"]
    fym_pn: float = _D["fym_pn"]
    fym_p2n: float = _D["fym_p2n"]
    sym_pn: float = _D["sym_pn"]
    sym_p2n: float = _D["sym_p2n"]
    fys_pn: float = _D["fys_pn"]
    fys_p2n: float = _D["fys_p2n"]
    sys_pn: float = _D["sys_pn"]
    sys_p2n: float = _D["sys_p2n"]
    cx: float = _D["cx"]  # tread longitudinal stiffness (relaxation), N/m
    cy: float = _D["cy"]  # tread lateral stiffness, N/m
    dx: float = _D["dx"]  # tread longitudinal damping, N s/m
    dy: float = _D["dy"]  # tread lateral damping, N s/m

    def table(self, n: int = 1) -> np.ndarray:
        """The parameters as an (n, N_PAR) float64 array, one row per wheel, columns in field order."""
        return np.tile(np.array(astuple(self), dtype=np.float64), (n, 1))


NAMES = tuple(f.name for f in fields(TMeasyParams))
N_PAR = len(NAMES)
(PN, PN_MAX, CZ, DZ, MU0, RR, R0, WIDTH, RIM, MASS, VN, OMRR, DFX0, DFX0_2, FXM, FXM_2, SXM, SXM_2, FXS,
 FXS_2, SXS, SXS_2, DFY0, DFY0_2, FYM, FYM_2, SYM, SYM_2, FYS, FYS_2, SYS, SYS_2, CX, CY, DX, DY) = range(N_PAR)  # fmt: skip


def guess_truck80(
    tyre_load: float,
    width: float,
    section_height: float,
    rim_radius: float,
    tyre_mass: float,
    damping_ratio: float = 0.5,
    pressure_ratio: float = 1.0,
) -> TMeasyParams:
    """Chrono's truck-tyre guess (80 % series): rated load (N, e.g. load index → kg · 9.81), width,
    section height (= width · aspect ratio) and rim radius (m), tyre mass (kg), damping ratio ζ,
    inflation-pressure ratio p_use/p_rated. pn = F/2 · ratio^0.8, Cz = F/(0.16 h), Dz = 2ζ√(Cz m)."""
    return TMeasyParams(
        **_truck80(tyre_load, width, section_height, rim_radius, tyre_mass, damping_ratio, pressure_ratio)
    )


def hmmwv_tmeasy(source: str = "json") -> TMeasyParams:
    """The HMMWV tyre as Chrono derives it: "json" (load index 108) or "cpp" (3850 lbf)."""
    return guess_truck80(**HMMWV_INPUTS[source])


def vertical_force(par: np.ndarray, deflection: np.ndarray, deflection_rate: np.ndarray) -> np.ndarray:
    """Fz = max(0, Cz δ + Dz δ') where δ > 0, else 0 (δ' > 0 while compressing)."""
    f = par[:, CZ] * deflection + par[:, DZ] * deflection_rate
    return np.where(deflection > 0.0, np.maximum(f, 0.0), 0.0)


def dynamic_radius(par: np.ndarray, deflection: np.ndarray) -> np.ndarray:
    """rD = 2/3 r0 + 1/3 (r0 - δ) = r0 - δ/3."""
    return par[:, R0] - np.maximum(deflection, 0.0) / 3.0


# ----------------------------------------------------------------------------- numpy reference


def _quad(q: np.ndarray, x1: np.ndarray, x2: np.ndarray) -> np.ndarray:
    return q * (2.0 * x1 - 0.5 * x2 - (x1 - 0.5 * x2) * q)


def _lin(q: np.ndarray, x1: np.ndarray, x2: np.ndarray) -> np.ndarray:
    return x1 + (x2 - x1) * (q - 1.0)


def curve_reference(s: Arr, df0: Arr, sm: Arr, fm: Arr, ss: Arr, fs: Arr) -> tuple[Arr, Arr]:
    """Generalized characteristic F(s) for s ≥ 0, and fos = F/s (dF0 at s = 0)."""
    sig = s / sm
    fos1 = df0 / (1.0 + sig * (sig + df0 * sm / fm - 2.0))
    sig = (s - sm) / (ss - sm)
    f2 = fm - (fm - fs) * sig * sig * (3.0 - 2.0 * sig)
    f = np.where(s <= sm, fos1 * s, np.where(s < ss, f2, fs))
    fos = np.where(s <= sm, fos1, f / np.where(s > 0.0, s, 1.0))
    return f, fos


def combined_reference(par: Arr, fz: Arr, sx: Arr, sy: Arr, mu: Arr) -> tuple[Arr, Arr, Arr, Arr, Arr]:
    """Steady-state Fx, Fy, the secant fos and the normalizing factors ŝx, ŝy from the slips (numpy)."""
    c = par.T
    q = np.minimum(np.maximum(fz, 1e-12), c[PN_MAX]) / c[PN]
    mu = np.maximum(mu, 1e-3)
    dfx0, dfy0 = _quad(q, c[DFX0], c[DFX0_2]), _quad(q, c[DFY0], c[DFY0_2])
    fxm, fym = mu * _quad(q, c[FXM], c[FXM_2]), mu * _quad(q, c[FYM], c[FYM_2])
    fxs, fys = mu * _quad(q, c[FXS], c[FXS_2]), mu * _quad(q, c[FYS], c[FYS_2])
    sxm, sym = mu * _lin(q, c[SXM], c[SXM_2]), mu * _lin(q, c[SYM], c[SYM_2])
    sxs, sys = mu * _lin(q, c[SXS], c[SXS_2]), mu * _lin(q, c[SYS], c[SYS_2])
    rx, ry = fxm / dfx0, fym / dfy0
    hx = sxm / (sxm + sym) + rx / (rx + ry)
    hy = sym / (sxm + sym) + ry / (rx + ry)
    snx, sny = sx / hx, sy / hy
    s = np.hypot(snx, sny)
    pos = s > 0.0
    cp = np.where(pos, snx / np.where(pos, s, 1.0), math.sqrt(0.5))
    sp = np.where(pos, sny / np.where(pos, s, 1.0), math.sqrt(0.5))
    f, fos = curve_reference(
        s,
        np.hypot(dfx0 * hx * cp, dfy0 * hy * sp),
        np.hypot(sxm * cp / hx, sym * sp / hy),
        np.hypot(fxm * cp, fym * sp),
        np.hypot(sxs * cp / hx, sys * sp / hy),
        np.hypot(fxs * cp, fys * sp),
    )
    on = fz > 0.0
    return np.where(on, f * cp, 0.0), np.where(on, f * sp, 0.0), np.where(on, fos, 0.0), hx, hy


def forces_reference(
    par: Arr, fz: Arr, vx: Arr, vy: Arr, omega: Arr, rd: Arr, mu: Arr, xe: Arr, ye: Arr, dt: float
) -> tuple[Arr, Arr, Arr, Arr, Arr, Arr, Arr]:
    """Plain-numpy tyre forces for n wheels; same interface and results as `forces`.

    Args: par (n, N_PAR); per wheel (n,): normal force fz, contact-point velocity vx, vy in the track
    plane (x along the wheel heading), spin omega, dynamic radius rd, mu_scale = mu/mu0, tread
    deflections xe, ye; dt > 0 advances the relaxation over dt, dt ≤ 0 gives the steady-state forces
    (xe, ye then pass through). Returns (Fx, Fy, My, sx, sy, xe, ye) at the contact point.
    """
    c = par.T
    vta = rd * np.abs(omega) + c[VN]
    vsx = vx - rd * omega
    sx, sy = -vsx / vta, -vy / vta
    fx, fy, fos, hx, hy = combined_reference(par, fz, sx, sy, mu)
    on = fz > 0.0
    my = np.where(on, -c[RR] * fz * rd * np.tanh(omega / c[OMRR]), 0.0)
    if dt <= 0.0:
        return fx, fy, my, sx, sy, xe.copy(), ye.copy()
    out = []
    for e, vt, vs, k, d in ((xe, vta * hx, vsx, c[CX], c[DX]), (ye, vta * hy, vy, c[CY], c[DY])):
        den = vt * d + fos
        a, b = -vt * k / den, -fos * vs / den
        e1 = (e + dt * b) / (1.0 - dt * a)
        out += [np.where(on, k * e1 + d * (a * e1 + b), 0.0), np.where(on, e1, 0.0)]
    return out[0], out[2], my, sx, sy, out[1], out[3]


# ----------------------------------------------------------------------------- numba kernel


@numba.njit(cache=True)
def _curve(s: float, df0: float, sm: float, fm: float, ss: float, fs: float) -> tuple[float, float]:
    if s <= sm:
        sig = s / sm
        fos = df0 / (1.0 + sig * (sig + df0 * sm / fm - 2.0))
        return fos * s, fos
    if s < ss:
        sig = (s - sm) / (ss - sm)
        f = fm - (fm - fs) * sig * sig * (3.0 - 2.0 * sig)
    else:
        f = fs
    return f, f / s


@numba.njit(cache=True)
def _relax(e: float, vt: float, vs: float, k: float, d: float, fos: float, dt: float) -> tuple[float, float]:
    den = vt * d + fos
    a = -vt * k / den
    b = -fos * vs / den
    e1 = (e + dt * b) / (1.0 - dt * a)
    return k * e1 + d * (a * e1 + b), e1


@numba.njit(cache=True)
def forces(
    par: Arr, fz: Arr, vx: Arr, vy: Arr, omega: Arr, rd: Arr, mu: Arr, xe: Arr, ye: Arr, dt: float
) -> tuple[Arr, Arr, Arr, Arr, Arr, Arr, Arr]:
    """Compiled per-wheel loop; arguments and results as `forces_reference`."""
    n = fz.shape[0]
    fx, fy, my = np.zeros(n), np.zeros(n), np.zeros(n)
    sxo, syo = np.zeros(n), np.zeros(n)
    xo, yo = xe.copy(), ye.copy()
    for i in range(n):
        p = par[i]
        vta = rd[i] * abs(omega[i]) + p[VN]
        vsx = vx[i] - rd[i] * omega[i]
        sx = -vsx / vta
        sy = -vy[i] / vta
        sxo[i], syo[i] = sx, sy
        if fz[i] <= 0.0:
            if dt > 0.0:
                xo[i], yo[i] = 0.0, 0.0
            continue
        q = min(fz[i], p[PN_MAX]) / p[PN]
        m = max(mu[i], 1e-3)
        dfx0 = q * (2.0 * p[DFX0] - 0.5 * p[DFX0_2] - (p[DFX0] - 0.5 * p[DFX0_2]) * q)
        dfy0 = q * (2.0 * p[DFY0] - 0.5 * p[DFY0_2] - (p[DFY0] - 0.5 * p[DFY0_2]) * q)
        fxm = m * (q * (2.0 * p[FXM] - 0.5 * p[FXM_2] - (p[FXM] - 0.5 * p[FXM_2]) * q))
        fym = m * (q * (2.0 * p[FYM] - 0.5 * p[FYM_2] - (p[FYM] - 0.5 * p[FYM_2]) * q))
        fxs = m * (q * (2.0 * p[FXS] - 0.5 * p[FXS_2] - (p[FXS] - 0.5 * p[FXS_2]) * q))
        fys = m * (q * (2.0 * p[FYS] - 0.5 * p[FYS_2] - (p[FYS] - 0.5 * p[FYS_2]) * q))
        sxm = m * (p[SXM] + (p[SXM_2] - p[SXM]) * (q - 1.0))
        sym = m * (p[SYM] + (p[SYM_2] - p[SYM]) * (q - 1.0))
        sxs = m * (p[SXS] + (p[SXS_2] - p[SXS]) * (q - 1.0))
        sys = m * (p[SYS] + (p[SYS_2] - p[SYS]) * (q - 1.0))
        rx = fxm / dfx0
        ry = fym / dfy0
        hx = sxm / (sxm + sym) + rx / (rx + ry)
        hy = sym / (sxm + sym) + ry / (rx + ry)
        snx = sx / hx
        sny = sy / hy
        s = math.hypot(snx, sny)
        if s > 0.0:
            cp, sp = snx / s, sny / s
        else:
            cp, sp = math.sqrt(0.5), math.sqrt(0.5)
        f, fos = _curve(
            s,
            math.hypot(dfx0 * hx * cp, dfy0 * hy * sp),
            math.hypot(sxm * cp / hx, sym * sp / hy),
            math.hypot(fxm * cp, fym * sp),
            math.hypot(sxs * cp / hx, sys * sp / hy),
            math.hypot(fxs * cp, fys * sp),
        )
        my[i] = -p[RR] * fz[i] * rd[i] * math.tanh(omega[i] / p[OMRR])
        if dt > 0.0:
            fx[i], xo[i] = _relax(xe[i], vta * hx, vsx, p[CX], p[DX], fos, dt)
            fy[i], yo[i] = _relax(ye[i], vta * hy, vy[i], p[CY], p[DY], fos, dt)
        else:
            fx[i], fy[i] = f * cp, f * sp
    return fx, fy, my, sxo, syo, xo, yo
