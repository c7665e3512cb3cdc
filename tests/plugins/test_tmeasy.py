"""TMeasy tyre (`plugins/vehicle/tmeasy.py`): Chrono's GuessTruck80Par numbers as printed in the
parameter digest, the pure and combined characteristics measured against Rill's definitions, the numba
kernel against the numpy reference, and the relaxation that a 2 ms explicit step needs."""

from __future__ import annotations

import math

import numpy as np
import pytest

from plugins.vehicle import tmeasy as tm

SETS = {"json": tm.hmmwv_tmeasy("json"), "cpp": tm.hmmwv_tmeasy("cpp")}

# /work/shared/reference/vehicle-and-soil-parameters.md, "Wheel and tyres", as printed: (at pn, at 2pn).
DIGEST = {
    "json": {"pn": 4905, "pn_max": 17168, "cz": 235455, "dz": 2975, "dfx0": (87193, 142540),
             "fxm": (4413, 7627), "sxm": (0.108, 0.124), "dfy0": (36303, 67203), "fym": (3722, 7125),
             "sym": (0.332, 0.332)},
    "cpp": {"pn": 8563, "pn_max": 29970, "cz": 411121, "dz": 3932, "dfx0": (152216, 248837),
            "fxm": (7704, 13315), "sxm": (0.108, 0.124), "dfy0": (63376, 117319), "fym": (6497, 12438),
            "sym": (0.332, 0.332)},
}  # fmt: skip


def steady(
    p: tm.TMeasyParams, fz: float, sx: np.ndarray | float, sy: np.ndarray | float, mu: float = 1.0
) -> tuple[np.ndarray, np.ndarray]:
    ax, ay = np.broadcast_arrays(np.asarray(sx, float), np.asarray(sy, float))
    n = ax.size
    fx, fy, *_ = tm.combined_reference(p.table(n), np.full(n, fz), ax.ravel(), ay.ravel(), np.full(n, mu))
    return fx, fy


def axis_values(p: tm.TMeasyParams, axis: str, load: int) -> tuple[float, float, float, float, float]:
    """(dF0, sM, FM, sS, FS) of one axis at pn (load 1) or 2 pn (load 2)."""
    k = "_pn" if load == 1 else "_p2n"
    v = [float(getattr(p, f"{name.format(axis)}{k}")) for name in ("df{}0", "s{}m", "f{}m", "s{}s", "f{}s")]
    return v[0], v[1], v[2], v[3], v[4]


def rill_curve(s: float, df0: float, sm: float, fm: float, ss: float, fs: float) -> float:
    """Rill's one-dimensional characteristic, written out again for s ≥ 0."""
    if s <= sm:
        sig = s / sm
        return df0 * s / (1.0 + sig * (sig + df0 * sm / fm - 2.0))
    if s < ss:
        sig = (s - sm) / (ss - sm)
        return fm - (fm - fs) * sig**2 * (3.0 - 2.0 * sig)
    return fs


def combined_limits(p: tm.TMeasyParams, fz: float, sx: float, sy: float) -> tuple[float, float, float, float]:
    """FM and sM (normalized slip) of the combined characteristic in this slip direction, and ŝx, ŝy."""
    q = min(fz, p.pn_max) / p.pn

    def quad(a: float, b: float) -> float:
        return q * (2 * a - b / 2 - (a - b / 2) * q)

    def lin(a: float, b: float) -> float:
        return a + (b - a) * (q - 1)

    dfx, dfy = quad(p.dfx0_pn, p.dfx0_p2n), quad(p.dfy0_pn, p.dfy0_p2n)
    fxm, fym = quad(p.fxm_pn, p.fxm_p2n), quad(p.fym_pn, p.fym_p2n)
    sxm, sym = lin(p.sxm_pn, p.sxm_p2n), lin(p.sym_pn, p.sym_p2n)
    hx = sxm / (sxm + sym) + (fxm / dfx) / (fxm / dfx + fym / dfy)
    hy = sym / (sxm + sym) + (fym / dfy) / (fxm / dfx + fym / dfy)
    phi = math.atan2(sy / hy, sx / hx)
    c, s = math.cos(phi), math.sin(phi)
    return math.hypot(fxm * c, fym * s), math.hypot(sxm * c / hx, sym * s / hy), hx, hy


def measure(p: tm.TMeasyParams, fz: float, axis: str) -> tuple[float, float, float, np.ndarray, np.ndarray]:
    """Initial slope (central difference at ±1e-5), maximum, its slip (2e-5 grid), and the curve."""
    grid = np.arange(0.0, 1.2, 2e-5)
    h = np.array([-1e-5, 1e-5])
    pick = 0 if axis == "x" else 1
    f0 = steady(p, fz, h, 0 * h)[pick] if axis == "x" else steady(p, fz, 0 * h, h)[pick]
    f = steady(p, fz, grid, 0 * grid)[pick] if axis == "x" else steady(p, fz, 0 * grid, grid)[pick]
    return (f0[1] - f0[0]) / 2e-5, float(f.max()), float(grid[f.argmax()]), grid, f


def test_defaults_are_the_json_set() -> None:
    assert tm.TMeasyParams() == SETS["json"]
    assert tm.TMeasyParams().table(4).shape == (4, tm.N_PAR)


@pytest.mark.parametrize("name", ["json", "cpp"])
def test_guess_truck80_reproduces_the_digest(name: str) -> None:
    inputs = tm.HMMWV_INPUTS[name]
    p = tm.guess_truck80(inputs["tyre_load"], inputs["width"], inputs["section_height"],
                         inputs["rim_radius"], inputs["tyre_mass"], damping_ratio=0.5)  # fmt: skip
    assert p == SETS[name]
    want = DIGEST[name]
    assert (round(p.pn), round(p.pn_max), round(p.cz), round(p.dz)) == (
        want["pn"], want["pn_max"], want["cz"], want["dz"])  # fmt: skip
    for key in ("dfx0", "fxm", "dfy0", "fym"):
        assert (round(getattr(p, f"{key}_pn")), round(getattr(p, f"{key}_p2n"))) == want[key], key
    for key in ("sxm", "sym"):
        assert (round(getattr(p, f"{key}_pn"), 3), round(getattr(p, f"{key}_p2n"), 3)) == want[key], key
    assert p.r0 == pytest.approx(0.4699, abs=5e-5) and p.rr == 0.015 and p.mu0 == 0.8


@pytest.mark.parametrize("name", ["json", "cpp"])
@pytest.mark.parametrize("load", [1, 2])
@pytest.mark.parametrize("axis", ["x", "y"])
def test_pure_slip_curve_matches_its_parameters(name: str, load: int, axis: str) -> None:
    p = SETS[name]
    df0, sm, fm, ss, fs = axis_values(p, axis, load)
    slope, fmax, smax, grid, f = measure(p, load * p.pn, axis)
    assert slope == pytest.approx(df0, rel=0.01)
    assert fmax == pytest.approx(fm, rel=0.01)
    assert smax == pytest.approx(sm, rel=0.01)
    sliding = grid > ss * 1.0001
    np.testing.assert_allclose(f[sliding], fs, rtol=1e-12)
    blend = (grid >= sm) & (grid < ss)  # cubic blend: falls monotonically from FM to FS
    assert (np.diff(f[blend]) <= 1e-9).all() and f[blend].min() >= fs - 1e-9 and f[blend].max() <= fm + 1e-9
    neg = steady(p, load * p.pn, -grid, 0 * grid) if axis == "x" else steady(p, load * p.pn, 0 * grid, -grid)
    np.testing.assert_array_equal(neg[0 if axis == "x" else 1], -f)  # odd symmetry
    np.testing.assert_array_equal(neg[1 if axis == "x" else 0], 0.0)  # nothing on the other axis


@pytest.mark.parametrize("name", ["json", "cpp"])
def test_combined_slip_on_the_axes_is_the_pure_curve(name: str) -> None:
    p = SETS[name]
    s = np.concatenate([np.linspace(0.0, 1.5, 3001), np.geomspace(1e-8, 1e-2, 50)])
    for load in (1, 2):
        for axis in ("x", "y"):
            want = np.array([rill_curve(v, *axis_values(p, axis, load)) for v in s])
            fx, fy = steady(p, load * p.pn, s, 0 * s) if axis == "x" else steady(p, load * p.pn, 0 * s, s)
            np.testing.assert_allclose(fx if axis == "x" else fy, want, rtol=1e-12, atol=1e-9)


@pytest.mark.parametrize("name", ["json", "cpp"])
def test_combined_force_never_exceeds_the_combined_maximum(name: str) -> None:
    p, rng = SETS[name], np.random.default_rng(3)
    for fz in rng.uniform(0.1, 3.5, 12) * p.pn:
        mag = 10.0 ** rng.uniform(-4, 0.5, 400)
        ang = rng.uniform(-math.pi, math.pi, 400)
        sx, sy = mag * np.cos(ang), mag * np.sin(ang)
        fx, fy = steady(p, fz, sx, sy)
        fm = np.array([combined_limits(p, fz, a, b)[0] for a, b in zip(sx, sy, strict=True)])
        assert (np.hypot(fx, fy) <= fm * (1 + 1e-12)).all()
        # ... and reaches it at s = sM, along the normalized slip direction (cos φ, sin φ).
        for phi in ang[:50]:
            _, _, hx, hy = combined_limits(p, fz, 1.0, 0.0)
            fm1, sm1, _, _ = combined_limits(p, fz, hx * math.cos(phi), hy * math.sin(phi))
            fx1, fy1 = steady(p, fz, hx * sm1 * math.cos(phi), hy * sm1 * math.sin(phi))
            assert math.hypot(fx1[0], fy1[0]) == pytest.approx(fm1, rel=1e-12)
            assert math.atan2(fy1[0], fx1[0]) == pytest.approx(phi, abs=1e-12)


@pytest.mark.parametrize("name", ["json", "cpp"])
@pytest.mark.parametrize("axis", ["x", "y"])
def test_load_between_pn_and_2pn_interpolates(name: str, axis: str) -> None:
    p = SETS[name]
    at = {load: measure(p, load * p.pn, axis)[:3] for load in (1.0, 1.5, 2.0)}
    for k in range(3):
        lo, hi = sorted((at[1.0][k], at[2.0][k]))
        assert lo - 1e-6 <= at[1.5][k] <= hi + 1e-6 or lo == pytest.approx(hi, rel=1e-3)
    df0_1, sm_1, fm_1, _, _ = axis_values(p, axis, 1)
    df0_2, sm_2, fm_2, _, _ = axis_values(p, axis, 2)
    # Quadratic through 0, (pn, X1), (2pn, X2) at 1.5 pn: 0.75 X1 + 0.375 X2; linear: the midpoint.
    assert at[1.5][0] == pytest.approx(0.75 * df0_1 + 0.375 * df0_2, rel=1e-3)
    assert at[1.5][1] == pytest.approx(0.75 * fm_1 + 0.375 * fm_2, rel=1e-6)
    assert at[1.5][2] == pytest.approx(0.5 * (sm_1 + sm_2), abs=2e-5)


def test_kinematic_slips_vertical_force_and_rolling_resistance() -> None:
    p = SETS["json"]
    par = p.table(3)
    rd = tm.dynamic_radius(par, np.array([0.03, 0.0, -0.01]))
    np.testing.assert_allclose(rd, [p.r0 - 0.01, p.r0, p.r0])
    fz = tm.vertical_force(par, np.array([0.02, 0.02, -0.01]), np.array([0.1, -10.0, 1.0]))
    np.testing.assert_allclose(fz, [p.cz * 0.02 + p.dz * 0.1, 0.0, 0.0])
    vx, vy, om = np.array([10.0, -3.0, 0.0]), np.array([0.5, 1.0, -0.2]), np.array([22.0, -5.0, 0.0])
    rd = np.full(3, 0.46)
    fz = np.array([p.pn, p.pn, p.pn])
    zero = np.zeros(3)
    fx, fy, my, sx, sy, _, _ = tm.forces_reference(par, fz, vx, vy, om, rd, np.ones(3), zero, zero, 0.0)
    vt = rd * np.abs(om) + p.v_n
    np.testing.assert_allclose(sx, -(vx - rd * om) / vt)
    np.testing.assert_allclose(sy, -vy / vt)
    np.testing.assert_allclose((fx, fy), steady_rows(p, fz, sx, sy))
    np.testing.assert_allclose(my, -p.rr * fz * rd * np.tanh(om / p.omega_rr))
    assert my[0] < 0 < my[1] and my[2] == 0
    # Above pn_max the characteristics stop growing; the rolling resistance still uses the true Fz.
    big = tm.forces_reference(par[:1], np.array([5 * p.pn]), vx[:1], vy[:1], om[:1], rd[:1], np.ones(1),
                              np.zeros(1), np.zeros(1), 0.0)  # fmt: skip
    cap = tm.forces_reference(par[:1], np.array([p.pn_max]), vx[:1], vy[:1], om[:1], rd[:1], np.ones(1),
                              np.zeros(1), np.zeros(1), 0.0)  # fmt: skip
    np.testing.assert_allclose(big[:2], cap[:2], rtol=1e-14)
    assert big[2][0] == pytest.approx(cap[2][0] * 5 * p.pn / p.pn_max)


def steady_rows(p: tm.TMeasyParams, fz: np.ndarray, sx: np.ndarray, sy: np.ndarray) -> np.ndarray:
    return np.array([np.concatenate(steady(p, f, a, b)) for f, a, b in zip(fz, sx, sy, strict=True)]).T


State = tuple[
    np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray
]


def random_states(n: int, rng: np.random.Generator) -> State:
    pick = rng.integers(0, 2, n)
    par = np.where(pick[:, None] == 0, SETS["json"].table(n), SETS["cpp"].table(n))
    pn = par[:, tm.PN]
    fz = rng.uniform(0.0, 4.0, n) * pn
    fz[rng.random(n) < 0.1] = 0.0
    fz[rng.random(n) < 0.03] *= -1.0
    rd = rng.uniform(0.40, 0.47, n)
    vx = rng.uniform(-30.0, 30.0, n) * rng.choice([1e-3, 1e-1, 1.0], n)
    vx[rng.random(n) < 0.1] = 0.0
    vy = rng.uniform(-8.0, 8.0, n) * rng.choice([0.0, 1e-2, 1.0], n)
    om = vx / rd * rng.uniform(0.5, 1.5, n) + rng.normal(0.0, 3.0, n) * rng.choice([0.0, 1.0], n)
    om[rng.random(n) < 0.1] = 0.0
    om[rng.random(n) < 0.05] *= -1.0
    mu = rng.uniform(0.1, 1.25, n)
    xe, ye = rng.uniform(-0.05, 0.05, (2, n)) * rng.choice([0.0, 1e-2, 1.0], (2, n))
    return par, fz, vx, vy, om, rd, mu, xe, ye


@pytest.mark.parametrize("dt", [0.0, 0.002])
def test_numba_kernel_equals_the_numpy_reference(dt: float) -> None:
    state = random_states(10_000, np.random.default_rng(11))
    want = tm.forces_reference(*state, dt)
    got = tm.forces(*state, dt)
    for name, a, b in zip(("fx", "fy", "my", "sx", "sy", "xe", "ye"), got, want, strict=True):
        assert np.isfinite(a).all(), name
        assert (np.abs(a - b) <= 1e-12 * np.maximum(1.0, np.abs(b))).all(), name
    off = state[1] <= 0.0
    assert off.sum() > 500
    for out in (got, want):
        assert (out[0][off] == 0).all() and (out[1][off] == 0).all() and (out[2][off] == 0).all()
        if dt > 0:
            assert (out[5][off] == 0).all() and (out[6][off] == 0).all()
    assert np.abs(got[0]).max() > 1000.0 and np.abs(got[1]).max() > 1000.0  # the states do load the tyre


def test_relaxed_forces_settle_on_the_steady_state() -> None:
    p = SETS["json"]
    par, one = p.table(2), np.ones(2)
    args = (one * 1.3 * p.pn, np.array([10.0, 0.3]), np.array([0.6, -0.05]), np.array([22.5, 0.0]),
            one * 0.46, one * 0.9)  # fmt: skip
    want = tm.forces(par, *args, np.zeros(2), np.zeros(2), 0.0)
    xe, ye = np.zeros(2), np.zeros(2)
    for _ in range(3000):
        fx, fy, _, _, _, xe, ye = tm.forces(par, *args, xe, ye, 0.002)
    np.testing.assert_allclose((fx, fy), want[:2], rtol=1e-7, atol=1e-6)
    np.testing.assert_allclose(xe * p.cx, want[0], rtol=1e-7, atol=1e-9)  # the tread spring carries it


@pytest.mark.parametrize("relax", [False, True])
def test_a_2ms_explicit_wheel_needs_the_relaxation(relax: bool) -> None:
    """One driven wheel at 0.5 m/s, spin integrated explicitly as MuJoCo does with applied forces."""
    p = SETS["json"]
    inertia = 0.6243 + 6.69  # rim + tyre spin inertia (digest), kg m^2
    par, fz, vx, mu = p.table(1), np.array([p.pn]), np.array([0.5]), np.ones(1)
    rd = tm.dynamic_radius(par, fz / p.cz)
    torque = 0.5 * p.fxm_pn * rd[0]
    om, xe, ye, fx_log = vx / rd, np.zeros(1), np.zeros(1), []
    for _ in range(500):
        fx, _, my, _, _, xe, ye = tm.forces(
            par, fz, vx, np.zeros(1), om, rd, mu, xe, ye, 0.002 if relax else 0.0
        )
        om = om + 0.002 * (torque - rd * fx + my) / inertia
        fx_log.append(fx[0])
    tail = np.array(fx_log[-100:])
    if relax:
        assert tail.std() < 1e-3 * p.fxm_pn
        assert tail.mean() == pytest.approx((torque + my[0]) / rd[0], rel=1e-3)
    else:  # the steady-state tyre chatters between the force limits at this step
        assert tail.std() > 0.2 * p.fxm_pn
