"""The `fk_box_clearance` shield: box SDF, clearance terms, the path filter, agreement with MuJoCo."""

from __future__ import annotations

import itertools
import time

import mujoco
import numpy as np
import pydantic
import pytest
import torch

import plugins.shields  # noqa: F401  (registers `fk_box_clearance`)
from abstractor import registry as reg
from abstractor.testing import ShieldContract
from plugins.derived.arm_fk import LINK_NAMES
from plugins.shields.fk_clearance import (
    DISTAL_LINKS,
    FkBoxClearance,
    FkBoxClearanceParams,
    box_samples,
    box_sdf,
)
from plugins.tracked.arm import HOME, JOINTS, LINKS, LOWER, UPPER, adjacent_pairs, arm_only_xml

MARGIN = 0.03
RAISED_GROUND = -0.9  # a ground the arm can reach (the default one, 1.83 m below the base, it cannot)
GROUND_DIVE = (0.0, 0.0, -1.57, 0.0)  # biceps level in front of the hull, elbow and wrist straight down
ONTO_THE_HULL = (2.0, 0.0, -1.5, 0.0)  # turned back over the hull's side, elbow down into it
FOLDED_BACK = (1.5, 1.0, -2.4, -0.5)  # shoulder pitched up, elbow folded back: the hand on the roof
FINGERS_ON_SHOULDER = (0.0, 0.3, -2.4, -1.6)  # elbow and wrist fully folded: the fingers reach the shoulder


class TestFkBoxClearanceContract(ShieldContract):
    plugin_name = "fk_box_clearance"


def shield(**params: float) -> FkBoxClearance:
    info = reg.shields.get("fk_box_clearance")
    made = info.obj(info.params.model_validate(params))
    assert isinstance(made, FkBoxClearance)
    return made


def q64(*rows: tuple[float, ...] | np.ndarray) -> torch.Tensor:
    return torch.tensor(np.array(rows, dtype=float), dtype=torch.float64)


def random_configurations(n: int, seed: int) -> np.ndarray:
    return np.random.default_rng(seed).uniform(LOWER, UPPER, size=(n, len(JOINTS)))


def scene_xml(ground_z: float, self_collide: bool = False) -> str:
    """The arm alone plus a ground plane at `ground_z` and the (unpadded) vehicle box, both static.

    The arm's boxes have contype 2 / conaffinity 1; the static geoms contype 1 / conaffinity 2, so
    they collide with the arm only. Parent filtering is off: otherwise MuJoCo would drop the shoulder's
    contacts with the world (its parent, the arm base, is welded to the world).
    """
    params = FkBoxClearanceParams()
    low, high = np.array(params.vehicle_box_min), np.array(params.vehicle_box_max)
    centre, half = (low + high) / 2, (high - low) / 2
    static = (
        f'    <geom name="ground" type="plane" size="20 20 0.1" pos="0 0 {ground_z}" contype="1" conaffinity="2"/>\n'
        f'    <geom name="vehicle" type="box" pos="{centre[0]} {centre[1]} {centre[2]}" '
        f'size="{half[0]} {half[1]} {half[2]}" contype="1" conaffinity="2"/>\n'
    )
    xml = arm_only_xml().replace("<worldbody>\n", "<worldbody>\n" + static)
    xml = xml.replace('<option gravity="0 0 -9.81"/>', '<option gravity="0 0 -9.81"><flag filterparent="disable"/></option>')  # fmt: skip
    if self_collide:
        xml = xml.replace('conaffinity="1"', 'conaffinity="3"')
    return xml


def mujoco_contacts(q: np.ndarray, xml: str) -> list[list[tuple[str, str, float]]]:
    """Per configuration, MuJoCo's penetrating contacts (dist < 0) as (arm link, other, dist).

    The shoulder's box stands on the hull roof (the mount): its contacts with the vehicle box, at a
    distance of 0 up to rounding, are left out.
    """
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    out = []
    for row in q:
        data.qpos[:] = row
        mujoco.mj_forward(model, data)
        found = []
        for contact in data.contact[: data.ncon]:
            names = [model.geom(contact.geom1).name, model.geom(contact.geom2).name]
            if contact.dist >= 0:
                continue
            links = [name.removesuffix("_box") for name in names if name.endswith("_box")]
            others = [name for name in names if not name.endswith("_box")]
            link, other = links[0], (others or links[1:])[0]
            if (link, other) != ("shoulder", "vehicle"):
                found.append((link, other, float(contact.dist)))
        out.append(found)
    return out


def test_registered_with_strict_params() -> None:
    info = reg.shields.get("fk_box_clearance")
    assert info.obj is FkBoxClearance and info.params is FkBoxClearanceParams
    params = FkBoxClearanceParams()
    np.testing.assert_allclose(params.vehicle_box_min, [-3.87, -0.85, -1.38], atol=1e-12)
    np.testing.assert_allclose(params.vehicle_box_max, [0.514, 0.85, 0.0], atol=1e-12)
    assert (params.vehicle_pad, params.ground_z, params.margin, params.checks) == (0.2, -1.83, 0.03, 5)
    for bad in (
        {"vehicle_box_min": [0.0, 0.0]},
        {"vehicle_box_min": [1.0, 0.0, 0.0], "vehicle_box_max": [0.5, 1.0, 1.0]},
        {"checks": 0},
        {"margin": -0.1},
        {"padding": 0.2},
    ):
        with pytest.raises(pydantic.ValidationError):
            FkBoxClearanceParams.model_validate(bad)


def brute_force_box_distance(points: np.ndarray, centre: np.ndarray, half: np.ndarray) -> np.ndarray:
    """Outside: distance to the nearest point of the box; inside: minus the distance to the nearest face."""
    nearest = np.clip(points, centre - half, centre + half)
    outside = np.linalg.norm(points - nearest, axis=-1)
    inside = np.all(np.abs(points - centre) < half, axis=-1)
    to_face = np.min(half - np.abs(points - centre), axis=-1)
    return np.where(inside, -to_face, outside)


def test_box_sdf_matches_brute_force() -> None:
    rng = np.random.default_rng(0)
    centre = rng.normal(size=(50, 1, 3))
    half = rng.uniform(0.05, 1.0, size=(50, 1, 3))
    points = centre + rng.uniform(-3.0, 3.0, size=(50, 200, 3)) * half
    expected = brute_force_box_distance(points, centre, half)
    tp, tc, th = torch.tensor(points), torch.tensor(centre), torch.tensor(half)
    got = box_sdf(tp, tc, th)
    np.testing.assert_allclose(got.numpy(), expected, atol=1e-12)
    assert (expected < 0).mean() > 0.02 and (expected > 0).mean() > 0.5  # both sides are exercised
    # The coordinate axis may sit elsewhere.
    moved = box_sdf(tp.movedim(-1, 1), tc.movedim(-1, 1), th.movedim(-1, 1), dim=1)
    np.testing.assert_allclose(moved.numpy(), expected, atol=1e-12)
    # Outside, it is the Euclidean distance to a densely sampled surface of one box.
    c, h = np.array([0.3, -0.2, 0.1]), np.array([0.4, 0.1, 0.25])
    grid = np.stack(np.meshgrid(*(np.linspace(-1, 1, 81),) * 3, indexing="ij"), axis=-1).reshape(-1, 3)
    surface = c + h * grid[np.abs(grid).max(axis=1) == 1]
    probes = c + rng.uniform(-3, 3, size=(100, 3)) * h
    probes = probes[np.abs(probes - c).max(axis=1) > 0]
    dense = np.linalg.norm(probes[:, None] - surface[None], axis=-1).min(axis=1)
    sdf = box_sdf(torch.tensor(probes), torch.tensor(c), torch.tensor(h)).numpy()
    outside = sdf > 0
    np.testing.assert_allclose(sdf[outside], dense[outside], atol=0.02)
    np.testing.assert_allclose(-sdf[~outside], dense[~outside], atol=0.02)


def test_samples_are_the_corners_and_the_centre() -> None:
    samples = box_samples(np.array([[1.0, 2.0, 3.0]]), np.array([[0.1, 0.2, 0.3]]))
    assert samples.shape == (1, 9, 3)
    np.testing.assert_allclose(samples[0, 8], [1.0, 2.0, 3.0])
    corners = {tuple(np.round(p, 9)) for p in samples[0, :8]}
    assert corners == {
        tuple(np.round(np.array([1.0, 2.0, 3.0]) + np.array(s) * [0.1, 0.2, 0.3], 9))
        for s in itertools.product((-1, 1), repeat=3)
    }
    points, _, _ = shield().link_points(q64(np.zeros(4)))
    assert points.shape == (1, len(LINKS), 9, 3)
    assert sorted(shield().pairs) == sorted(
        (a.name, b.name)
        for a, b in itertools.permutations(LINKS, 2)
        if frozenset((a.name, b.name)) not in adjacent_pairs()
    )
    assert len(shield().pairs) == 24  # 21 unordered pairs minus 9 joined or welded, both directions


def numpy_clearance(q: np.ndarray, params: FkBoxClearanceParams) -> np.ndarray:
    """κ per configuration with plain loops, from MuJoCo's link poses (an independent FK)."""
    model = mujoco.MjModel.from_xml_string(arm_only_xml())
    data = mujoco.MjData(model)
    low, high = np.array(params.vehicle_box_min), np.array(params.vehicle_box_max)
    vehicle_c, vehicle_h = (low + high) / 2, (high - low) / 2 + params.vehicle_pad
    out = []
    for row in q:
        data.qpos[:] = row
        mujoco.mj_kinematics(model, data)
        frames = {
            link.name: (data.site(link.name).xmat.reshape(3, 3).copy(), data.site(link.name).xpos.copy())
            for link in LINKS
        }
        world = {}
        for link in LINKS:
            rotation, origin = frames[link.name]
            local = box_samples(np.array([link.box_center]), np.array([link.box_half]))[0]
            world[link.name] = local @ rotation.T + origin
        kappa = min(p[2] - params.ground_z for pts in world.values() for p in pts)
        for name in DISTAL_LINKS:
            kappa = min(kappa, brute_force_box_distance(world[name], vehicle_c, vehicle_h).min())
        for a, b in itertools.permutations(LINKS, 2):
            if frozenset((a.name, b.name)) in adjacent_pairs():
                continue
            rotation, origin = frames[b.name]
            local = (world[a.name] - origin) @ rotation
            distance = brute_force_box_distance(local, np.array(b.box_center), np.array(b.box_half))
            kappa = min(kappa, distance.min())
        out.append(kappa)
    return np.array(out)


def test_clearance_matches_a_per_env_reference_and_is_batched() -> None:
    q = random_configurations(100, seed=3)
    q = np.concatenate([q, [HOME, GROUND_DIVE, ONTO_THE_HULL, FOLDED_BACK, FINGERS_ON_SHOULDER]])
    for ground_z in (-1.83, RAISED_GROUND):
        guard = shield(ground_z=ground_z)
        batched = guard.clearance(q64(*q))
        assert batched.shape == (len(q),) and batched.dtype == torch.float64
        np.testing.assert_allclose(batched.numpy(), numpy_clearance(q, guard.params), atol=1e-9)  # type: ignore[arg-type]
        alone = torch.cat([guard.clearance(q64(row)) for row in q])
        torch.testing.assert_close(batched, alone, rtol=0, atol=1e-12)
        single = guard.clearance(q64(*q).float())
        assert single.dtype == torch.float32
        assert (single.double() - batched).abs().max() < 1e-4


def test_home_is_safe() -> None:
    guard = shield()
    terms = {k: float(v) for k, v in guard.clearance_terms(q64(HOME)).items()}
    assert min(terms.values()) > MARGIN, terms
    assert float(guard.clearance(q64(HOME))) > MARGIN
    step = HOME + np.array([0.05, -0.05, 0.05, 0.05])
    filtered, rejected = guard.filter(q64(HOME), q64(step))
    assert not rejected.any()
    torch.testing.assert_close(filtered, q64(step))


def test_the_default_ground_is_out_of_reach() -> None:
    grid = torch.cartesian_prod(
        *(torch.linspace(float(lo), float(hi), n, dtype=torch.float64) for lo, hi, n in zip(LOWER, UPPER, (3, 21, 25, 17), strict=True))
    )  # fmt: skip
    lowest = float(shield().clearance_terms(grid)["ground"].min())
    assert lowest > 0.25, lowest  # the arm's lowest point stays about 0.3 m above the ground


def test_driving_the_tool_into_the_ground_is_rejected() -> None:
    guard = shield(ground_z=RAISED_GROUND)
    terms = {k: float(v) for k, v in guard.clearance_terms(q64(GROUND_DIVE)).items()}
    assert terms["ground"] < 0 < MARGIN < min(terms["vehicle"], terms["self"]), terms
    assert mujoco_contacts(np.array([GROUND_DIVE]), scene_xml(RAISED_GROUND))[0], "MuJoCo sees no contact"
    assert {c[1] for c in mujoco_contacts(np.array([GROUND_DIVE]), scene_xml(RAISED_GROUND))[0]} == {"ground"}
    current = q64(HOME)
    filtered, rejected = guard.filter(current, q64(GROUND_DIVE))
    assert rejected.tolist() == [True]
    assert torch.equal(filtered, current)
    assert float(shield().clearance(q64(GROUND_DIVE))) > MARGIN  # safe above the real ground


@pytest.mark.parametrize("q", [ONTO_THE_HULL, FOLDED_BACK], ids=["turned_over_the_side", "folded_back"])
def test_folding_onto_the_hull_is_caught(q: tuple[float, ...]) -> None:
    guard = shield()
    terms = {k: float(v) for k, v in guard.clearance_terms(q64(q)).items()}
    assert terms["vehicle"] < 0, terms
    contacts = mujoco_contacts(np.array([q]), scene_xml(-1.83))[0]
    assert any(other == "vehicle" and link in DISTAL_LINKS for link, other, _ in contacts), contacts
    filtered, rejected = guard.filter(q64(HOME), q64(q))
    assert rejected.tolist() == [True] and torch.equal(filtered, q64(HOME))


def test_self_collision_is_caught() -> None:
    guard = shield()
    terms = {k: float(v) for k, v in guard.clearance_terms(q64(FINGERS_ON_SHOULDER)).items()}
    assert terms["self"] < 0, terms  # (the fingers are down by the roof, so κ_vehicle fires as well)
    contacts = mujoco_contacts(np.array([FINGERS_ON_SHOULDER]), scene_xml(-1.83, self_collide=True))[0]
    assert {(link, other) for link, other, _ in contacts} >= {
        ("shoulder", "finger_left"),
        ("shoulder", "finger_right"),
    }
    _, rejected = guard.filter(q64(HOME), q64(FINGERS_ON_SHOULDER))
    assert rejected.tolist() == [True]


def test_filter_checks_the_path_and_clips() -> None:
    current, proposed = (0.1, 0.1, -1.5, -0.35), (1.4, 1.4, -2.4, 1.0)  # swinging round low over the hull
    guard = shield()
    path = [np.array(current) + k / 5 * (np.array(proposed) - current) for k in range(6)]
    kappa = guard.clearance(q64(*path))
    assert kappa[0] > MARGIN and kappa[-1] > MARGIN and kappa.min() < 0, kappa
    _, rejected = guard.filter(q64(current), q64(proposed))
    assert rejected.tolist() == [True]
    _, rejected = shield(checks=1).filter(q64(current), q64(proposed))  # the endpoint alone is clear
    assert rejected.tolist() == [False]
    # Beyond the limits: clipped, then checked.
    wild = HOME + np.array([0.0, 0.0, 0.0, 5.0])
    filtered, rejected = guard.filter(q64(HOME), q64(wild))
    assert rejected.tolist() == [False]
    torch.testing.assert_close(filtered, q64(np.clip(wild, LOWER, UPPER)))


def test_filter_is_batched_and_row_independent() -> None:
    rng = np.random.default_rng(5)
    current = q64(*random_configurations(64, seed=4))
    current[:32] = q64(HOME)
    proposed = current + torch.tensor(rng.normal(scale=0.4, size=(64, 4)))
    guard = shield()
    filtered, rejected = guard.filter(current, proposed)
    assert filtered.shape == (64, 4) and rejected.shape == (64,) and rejected.dtype == torch.bool
    assert 0 < int(rejected.sum()) < 64
    for n in range(64):
        one, flag = guard.filter(current[n : n + 1], proposed[n : n + 1])
        torch.testing.assert_close(filtered[n : n + 1], one, rtol=0, atol=0)
        assert bool(flag) == bool(rejected[n])
    torch.testing.assert_close(filtered[rejected], current[rejected], rtol=0, atol=0)
    clipped = torch.maximum(torch.minimum(proposed, torch.tensor(UPPER)), torch.tensor(LOWER))
    torch.testing.assert_close(filtered[~rejected], clipped[~rejected], rtol=0, atol=0)
    single, single_rejected = guard.filter(current.float(), proposed.float())
    assert single.dtype == torch.float32
    assert (single_rejected != rejected).sum() <= 1  # float32 may flip a configuration right at the margin


def reaching_down_in_front(n: int, seed: int) -> np.ndarray:
    """Configurations with the forearm hanging in front of the hull (where only the ground is near)."""
    low, high = np.array([-0.4, -0.1, -2.0, -1.0]), np.array([0.4, 0.4, -1.2, 1.0])
    return np.random.default_rng(seed).uniform(low, high, size=(n, len(JOINTS)))


@pytest.mark.parametrize(
    ("ground_z", "region"),
    [(-1.83, "anywhere"), (RAISED_GROUND, "anywhere"), (RAISED_GROUND, "in_front")],
)
def test_no_false_negatives_against_mujoco(ground_z: float, region: str) -> None:
    q = random_configurations(200, seed=0) if region == "anywhere" else reaching_down_in_front(200, seed=8)
    guard = shield(ground_z=ground_z)
    kappa = guard.clearance(q64(*q)).numpy()
    hit = {"ground": 0, "vehicle": 0}
    for n, contacts in enumerate(mujoco_contacts(q, scene_xml(ground_z))):
        for other in hit:
            links = {link for link, what, _ in contacts if what == other}
            if other == "vehicle":
                links &= set(DISTAL_LINKS)
            if links:
                hit[other] += 1
                assert kappa[n] < MARGIN, (q[n], other, links, kappa[n])
    terms = guard.clearance_terms(q64(*q))
    ground_only = int(((terms["ground"] < MARGIN) & (terms["vehicle"] >= MARGIN)).sum())
    print(
        f"fk_box_clearance, ground at {ground_z} m, {region}: of 200 configurations MuJoCo puts "
        f"{hit['ground']} into the ground and {hit['vehicle']} into the vehicle (distal links), all with "
        f"κ < margin; the shield rejects {int((kappa < MARGIN).sum())}, {ground_only} by the ground alone"
    )
    if ground_z != RAISED_GROUND:
        assert hit["ground"] == 0 and hit["vehicle"] > 20
    elif region == "anywhere":
        assert hit["ground"] > 20 and hit["vehicle"] > 20
    else:
        assert hit["ground"] > 20 and ground_only > 20


@pytest.mark.xfail(
    strict=True,
    raises=AssertionError,
    reason="the paper's check tests only the distal links against the vehicle box: the biceps dipping "
    "into the hull's front edge (shoulder pitch below about -0.23 rad with |yaw| below about 0.5: about 1 % of uniform configurations, up to 0.16 m deep) is missed",
)
def test_no_false_negatives_for_the_biceps_against_the_hull() -> None:
    q = np.concatenate([random_configurations(200, seed=0), [[0.0, -0.4, 0.3, 0.0]]])
    kappa = shield().clearance(q64(*q)).numpy()
    missed = [
        (q[n].round(3).tolist(), round(min(d for link, other, d in contacts if (link, other) == ("biceps", "vehicle")), 3), round(float(kappa[n]), 3))
        for n, contacts in enumerate(mujoco_contacts(q, scene_xml(-1.83)))
        if ("biceps", "vehicle") in {(link, other) for link, other, _ in contacts} and kappa[n] >= MARGIN
    ]  # fmt: skip
    print(f"fk_box_clearance: biceps in the hull with κ ≥ margin (q, MuJoCo dist, κ): {missed}")
    assert not missed


def test_observation_is_the_clipped_scaled_clearance() -> None:
    guard = shield()
    q = q64(HOME, ONTO_THE_HULL, FOLDED_BACK, *random_configurations(50, seed=6))
    kappa = guard.clearance(q)
    torch.testing.assert_close(guard.observation(q), kappa.clamp(-1, 1) / 0.5)
    assert guard.observation(q).shape == (53,)


def test_timing_at_4096_envs() -> None:
    guard = shield()
    q = torch.tensor(random_configurations(4096, seed=7))
    for dtype in (torch.float64, torch.float32):
        batch = q.to(dtype)
        guard.clearance(batch)
        start = time.perf_counter()
        guard.clearance(batch)
        elapsed = time.perf_counter() - start
        current = batch
        proposed = batch + 0.05
        guard.filter(current, proposed)
        start = time.perf_counter()
        guard.filter(current, proposed)
        filtering = time.perf_counter() - start
        print(
            f"fk_box_clearance at 4,096 envs, {dtype}: clearance {elapsed * 1e3:.1f} ms, "
            f"filter ({guard.params.checks} checks) {filtering * 1e3:.1f} ms"  # type: ignore[attr-defined]
        )


def test_misuse_is_reported() -> None:
    guard = shield()
    with pytest.raises(ValueError, match=r"\(batch, 4\)"):
        guard.clearance(torch.zeros(3))
    with pytest.raises(ValueError, match=r"\(batch, 4\)"):
        guard.clearance(torch.zeros(2, 4, dtype=torch.long))
    with pytest.raises(ValueError, match="differ"):
        guard.filter(torch.zeros(2, 4), torch.zeros(3, 4))
    assert LINK_NAMES[0] == "shoulder"
