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
    MOUNTED_LINKS,
    PROXIMAL_LINKS,
    FkBoxClearance,
    FkBoxClearanceParams,
    box_samples,
    box_sdf,
    edge_samples,
)
from plugins.tracked import mjcf
from plugins.tracked.arm import HOME, JOINTS, LINKS, LOWER, UPPER, adjacent_pairs, arm_only_xml
from plugins.tracked.m113 import HULL_MAX, HULL_MIN, M113, MOUNT, ground_z_in_arm_base, hull_in_arm_base

MARGIN = 0.03
GROUND = ground_z_in_arm_base()  # the real ground in the arm-base frame (about 1.83 m below the base)
RAISED_GROUND = -0.9  # a ground the arm reaches almost everywhere in front and beside the vehicle
HULL_FRONT = hull_in_arm_base()[1][0]  # the hull's front face, x in the arm-base frame
GROUND_DIVE = (0.0, 0.0, -1.57, 0.0)  # biceps level in front of the hull, elbow and wrist straight down
REACH_DOWN = (0.0, -0.8, -0.77, 0.0)  # biceps down past the hull's front edge, forearm hanging straight down
# Shoulder pitched fully down: the biceps cuts the hull's front edge.
BICEPS_INTO_THE_EDGE = (0.0, -1.3, 0.4, 0.0)
ONTO_THE_HULL = (2.0, 0.0, -1.5, 0.0)  # turned back over the hull's side, elbow down into it
FOLDED_BACK = (1.5, 1.0, -2.4, -0.5)  # shoulder pitched up, elbow folded back: the hand on the roof
# Elbow 0.6 rad past its limit: the forearm and wrist hit the shoulder.
FOLDED_TOO_FAR = (0.0, 0.6, -3.0, -1.6)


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
    # The defaults are the hull and the ground seen from the arm mount (plugins.tracked.m113).
    np.testing.assert_allclose(params.vehicle_box_min, np.subtract(HULL_MIN, MOUNT), atol=1e-12)
    np.testing.assert_allclose(params.vehicle_box_max, np.subtract(HULL_MAX, MOUNT), atol=1e-12)
    assert params.ground_z == pytest.approx(-(M113().ride_height + MOUNT[2]), abs=1e-12)
    assert params.vehicle_box_max[2] == 0.0  # the arm base stands on the roof
    assert (params.vehicle_pad, params.margin, params.checks, params.edge_spacing) == (0.2, 0.03, 5, 0.1)
    for bad in (
        {"vehicle_box_min": [0.0, 0.0]},
        {"vehicle_box_min": [1.0, 0.0, 0.0], "vehicle_box_max": [0.5, 1.0, 1.0]},
        {"checks": 0},
        {"margin": -0.1},
        {"edge_spacing": 0.0},
        {"padding": 0.2},
    ):
        with pytest.raises(pydantic.ValidationError):
            FkBoxClearanceParams.model_validate(bad)


def test_the_shield_and_the_backend_share_the_hull_the_mount_and_the_ground() -> None:
    """The MJCF's hull geom and arm base are the constants the shield's defaults come from."""
    spec = M113()
    model = mujoco.MjModel.from_xml_string(mjcf.tracked_xml(spec, "reach", 0.002))
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    hull = model.geom("hull")
    np.testing.assert_allclose(
        data.geom_xpos[hull.id] - hull.size, np.add(HULL_MIN, (0, 0, spec.ride_height)), atol=1e-6
    )
    np.testing.assert_allclose(
        data.geom_xpos[hull.id] + hull.size, np.add(HULL_MAX, (0, 0, spec.ride_height)), atol=1e-6
    )
    base = data.body("arm_base").xpos
    np.testing.assert_allclose(base, np.add(MOUNT, (0, 0, spec.ride_height)), atol=1e-12)
    params = FkBoxClearanceParams()
    assert params.ground_z == pytest.approx(-base[2], abs=1e-12)  # the ground plane is z = 0
    np.testing.assert_allclose(params.vehicle_box_min, data.geom_xpos[hull.id] - hull.size - base, atol=1e-6)
    np.testing.assert_allclose(params.vehicle_box_max, data.geom_xpos[hull.id] + hull.size - base, atol=1e-6)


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


def test_samples_are_the_corners_the_centre_and_the_edges() -> None:
    centre, half, spacing = np.array([1.0, 2.0, 3.0]), np.array([0.45, 0.06, 0.025]), 0.1
    samples = box_samples(centre, half, spacing)
    counts = [edge_samples(2 * h, spacing) for h in half]
    assert counts == [8, 1, 0]  # 0.9 m: 9 gaps of 0.1 m; 0.12 m: 2 of 0.06 m; 0.05 m: none needed
    assert samples.shape == (9 + 4 * sum(counts), 3)
    corners = {tuple(np.round(p, 9)) for p in samples[:8]}
    assert corners == {
        tuple(np.round(centre + np.array(s) * half, 9)) for s in itertools.product((-1, 1), repeat=3)
    }
    np.testing.assert_allclose(samples[8], centre)
    unit = (samples - centre) / half
    assert np.all(np.sum(np.isclose(np.abs(unit[9:]), 1.0), axis=1) == 2)  # on an edge, not a corner
    # Along every edge, neighbouring samples (corners included) are at most `spacing` apart.
    for axis in range(3):
        others = [a for a in range(3) if a != axis]
        for signs in itertools.product((-1.0, 1.0), repeat=2):
            on_edge = np.all(np.isclose(unit[:, others], signs), axis=1)
            along = np.sort(samples[on_edge, axis])
            assert len(along) == counts[axis] + 2
            assert np.diff(along).max() <= spacing + 1e-12
    assert edge_samples(0.1, 0.1) == 0 and edge_samples(0.1000001, 0.1) == 1
    guard = shield()
    assert len(guard.samples) == sum(
        len(box_samples(np.array(link.box_center), np.array(link.box_half), 0.1)) for link in LINKS
    )
    assert len(guard.samples) == 191  # 13 to 53 per link
    points, _, _ = guard.link_points(q64(np.zeros(4)))
    assert points.shape == (1, len(guard.samples), 3)
    assert sorted(guard.pairs) == sorted(
        (a.name, b.name)
        for a, b in itertools.permutations(LINKS, 2)
        if frozenset((a.name, b.name)) not in adjacent_pairs()
    )
    assert len(guard.pairs) == 24  # 21 unordered pairs minus 9 joined or welded, both directions
    assert {*MOUNTED_LINKS, *PROXIMAL_LINKS, *DISTAL_LINKS} == set(LINK_NAMES)
    assert guard.proximal_pad == pytest.approx(0.1 / 2 - MARGIN)
    assert shield(margin=0.08).proximal_pad == 0.0


def test_the_biceps_stays_out_of_the_padded_box_at_its_mount() -> None:
    """Why only the shoulder is left out: the biceps' points at its joint are above the padded box."""
    guard = shield()
    q = q64(*random_configurations(2000, seed=11))
    points, _, translation = guard.link_points(q)
    biceps = LINK_NAMES.index("biceps")
    near_joint = points[:, guard.point_link == biceps]
    near_joint = near_joint[(near_joint - translation[:, biceps, None]).norm(dim=-1) < 0.1]
    assert near_joint.numel() and float(near_joint[:, 2].min()) > guard.params.vehicle_pad  # type: ignore[attr-defined]


def numpy_clearance(q: np.ndarray, params: FkBoxClearanceParams) -> np.ndarray:
    """κ per configuration with plain loops, from MuJoCo's link poses (an independent FK)."""
    model = mujoco.MjModel.from_xml_string(arm_only_xml())
    data = mujoco.MjData(model)
    low, high = np.array(params.vehicle_box_min), np.array(params.vehicle_box_max)
    vehicle_c = (low + high) / 2
    pads = dict.fromkeys(DISTAL_LINKS, params.vehicle_pad) | dict.fromkeys(
        PROXIMAL_LINKS, max(params.edge_spacing / 2 - params.margin, 0.0)
    )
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
            local = box_samples(np.array(link.box_center), np.array(link.box_half), params.edge_spacing)
            world[link.name] = local @ rotation.T + origin
        kappa = min(p[2] - params.ground_z for pts in world.values() for p in pts)
        for name, pad in pads.items():
            vehicle_h = (high - low) / 2 + pad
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
    named = [HOME, GROUND_DIVE, REACH_DOWN, BICEPS_INTO_THE_EDGE, ONTO_THE_HULL, FOLDED_BACK, FOLDED_TOO_FAR]
    q = np.concatenate([q, named])
    for ground_z in (GROUND, RAISED_GROUND):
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
    assert terms["vehicle"] > 0.1 and terms["ground"] > 1.0, terms  # well clear of the padded hull
    assert float(guard.clearance(q64(HOME))) > MARGIN
    tool = guard.kinematics(q64(HOME)).tool[0]
    # In front of the hull, below the roof, above the ground.
    assert tool[0] > HULL_FRONT + 0.5 and GROUND < float(tool[2]) < 0.0
    step = HOME + np.array([0.05, -0.05, 0.05, 0.05])
    filtered, rejected = guard.filter(q64(HOME), q64(step))
    assert not rejected.any()
    torch.testing.assert_close(filtered, q64(step))


def test_the_default_ground_is_within_reach_in_front_of_the_hull() -> None:
    """Over a grid, the tool gets below the ground in front of the hull with the vehicle and self terms
    clear; with the ground term too, the shield lets it down to a few centimetres above the ground."""
    grid = torch.cartesian_prod(
        *(torch.linspace(float(lo), float(hi), n, dtype=torch.float64) for lo, hi, n in zip((-0.2, *LOWER[1:]), (0.2, *UPPER[1:]), (3, 28, 29, 17), strict=True))
    )  # fmt: skip
    guard = shield()
    terms = guard.clearance_terms(grid)
    tool = guard.kinematics(grid).tool
    clear = (terms["vehicle"] >= MARGIN) & (terms["self"] >= MARGIN) & (tool[:, 0] > HULL_FRONT)
    lowest = float(tool[clear, 2].min())
    allowed = clear & (terms["ground"] >= MARGIN)
    lowest_allowed = float(tool[allowed, 2].min())
    print(f"fk_box_clearance: lowest tool z in front of the hull {lowest:.3f} m (ground {GROUND:.3f} m); "
          f"with the ground term {lowest_allowed - GROUND:.3f} m above the ground")  # fmt: skip
    assert lowest < GROUND - 0.03
    assert GROUND + MARGIN < lowest_allowed < GROUND + 0.15


def test_driving_the_tool_into_the_ground_is_rejected() -> None:
    for ground_z, q in ((RAISED_GROUND, GROUND_DIVE), (GROUND, REACH_DOWN)):
        guard = shield(ground_z=ground_z)
        terms = {k: float(v) for k, v in guard.clearance_terms(q64(q)).items()}
        assert terms["ground"] < 0 < MARGIN < min(terms["vehicle"], terms["self"]), (q, terms)
        contacts = mujoco_contacts(np.array([q]), scene_xml(ground_z))[0]
        assert contacts, f"MuJoCo sees no contact at {q}"
        assert {c[1] for c in contacts} == {"ground"}
        current = q64(HOME)
        filtered, rejected = guard.filter(current, q64(q))
        assert rejected.tolist() == [True]
        assert torch.equal(filtered, current)
    assert float(shield().clearance(q64(GROUND_DIVE))) > MARGIN  # safe above the real ground


@pytest.mark.parametrize(
    ("q", "links"),
    [(ONTO_THE_HULL, DISTAL_LINKS), (FOLDED_BACK, DISTAL_LINKS), (BICEPS_INTO_THE_EDGE, PROXIMAL_LINKS)],
    ids=["turned_over_the_side", "folded_back", "biceps_into_the_front_edge"],
)
def test_running_into_the_hull_is_caught(q: tuple[float, ...], links: tuple[str, ...]) -> None:
    guard = shield()
    terms = {k: float(v) for k, v in guard.clearance_terms(q64(q)).items()}
    assert terms["vehicle"] < 0, terms
    contacts = mujoco_contacts(np.array([q]), scene_xml(GROUND))[0]
    assert any(other == "vehicle" and link in links for link, other, _ in contacts), contacts
    filtered, rejected = guard.filter(q64(HOME), q64(q))
    assert rejected.tolist() == [True] and torch.equal(filtered, q64(HOME))


def test_no_self_collision_within_the_joint_limits() -> None:
    """The forearm is longer than the biceps: folded, it passes the shoulder, so no two moving links meet."""
    grid = torch.cartesian_prod(
        *(torch.linspace(float(lo), float(hi), n, dtype=torch.float64) for lo, hi, n in zip(LOWER, UPPER, (3, 15, 25, 17), strict=True))
    )  # fmt: skip
    own = shield().clearance_terms(grid)["self"]
    # At most 0.2 m: the end effector is one wrist length from the forearm's box.
    assert float(own.min()) > 0.14 and float(own.max()) <= 0.2 + 1e-9


def test_self_collision_is_caught() -> None:
    """Beyond the elbow's limit the forearm hits the shoulder; `filter` clips such a proposal first."""
    guard = shield()
    terms = {k: float(v) for k, v in guard.clearance_terms(q64(FOLDED_TOO_FAR)).items()}
    assert terms["self"] < 0, terms  # (the hand is down by the roof, so κ_vehicle fires as well)
    contacts = mujoco_contacts(np.array([FOLDED_TOO_FAR]), scene_xml(GROUND, self_collide=True))[0]
    assert {(link, other) for link, other, _ in contacts} >= {("shoulder", "elbow"), ("shoulder", "wrist")}
    clipped = np.clip(FOLDED_TOO_FAR, LOWER, UPPER)
    assert float(guard.clearance_terms(q64(clipped))["self"]) > MARGIN
    filtered, _ = guard.filter(q64(HOME), q64(FOLDED_TOO_FAR))
    assert float(guard.clearance_terms(filtered)["self"]) > MARGIN


def test_filter_checks_the_path_and_clips() -> None:
    # Swinging round the hull's front corner and up: half-way the hand sweeps through the side's padding.
    current, proposed = (-0.3, 0.0, -1.7, 1.1), (-1.8, 0.8, -1.7, 1.1)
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


def test_slide_takes_the_longest_clear_partial_step_and_still_flags_the_rejection() -> None:
    cases = [
        ((-0.3, 0.0, -1.7, 1.1), (-1.8, 0.8, -1.7, 1.1)),
        (tuple(HOME), REACH_DOWN),
    ]
    current = q64(*[c for c, _ in cases])
    proposed = q64(*[p for _, p in cases])
    held, rejected = shield().filter(current, proposed)
    assert rejected.all() and torch.equal(held, current)
    guard = shield(fallback="slide")
    slid, flagged = guard.filter(current, proposed)
    assert flagged.all()  # the task still penalizes leaning on the shield
    assert not torch.equal(slid, current)
    for row in range(len(cases)):
        moved = (slid[row] - current[row]).abs() > 1e-12
        if not moved.any():
            continue
        # Only some joints moved, each by its full step component, and the way there is clear.
        assert 1 <= int(moved.sum()) < 4
        torch.testing.assert_close(slid[row][moved], proposed[row][moved])
        _, blocked = guard.filter(current[row : row + 1], slid[row : row + 1])
        assert not blocked.any()
        # It is the longest such step: no clear candidate moving other joints goes farther.
        step = proposed[row] - current[row]
        for keep in [*itertools.combinations(range(4), 3), *itertools.combinations(range(4), 1)]:
            mask = torch.zeros(4, dtype=torch.bool)
            mask[list(keep)] = True
            candidate = torch.where(mask, proposed[row], current[row])
            _, no = guard.filter(current[row : row + 1], candidate[None])
            if not no.any():
                assert float(step[mask].norm()) <= float((slid[row] - current[row]).norm()) + 1e-12


def test_clearance_gradient_matches_the_change_of_clearance_along_a_small_step() -> None:
    guard = shield()
    q = q64(*random_configurations(32, seed=11))
    gradient = guard.clearance_gradient(q, h=1e-5)
    direction = torch.tensor(np.random.default_rng(12).normal(size=(32, 4)))
    direction /= direction.norm(dim=-1, keepdim=True)
    eps = 1e-6
    change = (guard.clearance(q + eps * direction) - guard.clearance(q - eps * direction)) / (2 * eps)
    predicted = (gradient * direction).sum(dim=-1)
    # κ is a minimum of smooth terms: away from ties the directional derivative is gradient · direction.
    close = (change - predicted).abs() < 1e-3
    assert int(close.sum()) >= 28, (change - predicted).abs()


def test_project_goes_at_least_as_far_as_slide_and_unsticks_a_stalled_arm() -> None:
    rng = np.random.default_rng(21)
    current = q64(*random_configurations(400, seed=20))
    proposed = current + torch.tensor(rng.normal(scale=0.5, size=(400, 4)))
    slide, project = shield(fallback="slide"), shield(fallback="project")
    start_clear = project.clearance(current) >= MARGIN
    current, proposed = current[start_clear], proposed[start_clear]
    slid, rejected = slide.filter(current, proposed)
    projected, flagged = project.filter(current, proposed)
    assert torch.equal(rejected, flagged) and int(rejected.sum()) >= 30
    clipped = torch.maximum(torch.minimum(proposed, torch.tensor(UPPER)), torch.tensor(LOWER))
    step = clipped - current

    def forward(out: torch.Tensor) -> torch.Tensor:
        return ((out - current) * step).sum(dim=-1)

    # slide's candidates are among project's, so project never goes less far along the proposal.
    assert (forward(projected) >= forward(slid) - 1e-12)[rejected].all()
    # Every move it makes is clear all the way, and inside the joint limits.
    moved = rejected & ((projected - current).abs() > 1e-12).any(dim=-1)
    _, blocked = project.filter(current[moved], projected[moved])
    assert not blocked.any()
    assert (projected >= torch.tensor(LOWER) - 1e-12).all() and (
        projected <= torch.tensor(UPPER) + 1e-12
    ).all()
    # Where slide stalls (every partial step blocked), project finds a way on for some arms.
    stalled = rejected & ~((slid - current).abs() > 1e-12).any(dim=-1)
    assert int(stalled.sum()) > 0 and int((stalled & moved).sum()) > 0
    # Accepted proposals are untouched.
    torch.testing.assert_close(projected[~rejected], clipped[~rejected], rtol=0, atol=0)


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
    """Configurations with the biceps down in front of the hull and the forearm hanging (−1.25 to −1.9 rad
    from the horizontal): the hand reaches the ground and below it."""
    rng = np.random.default_rng(seed)
    pitch = rng.uniform(-0.95, -0.6, size=n)
    forearm = rng.uniform(-1.9, -1.25, size=n)
    q = np.stack(
        [rng.uniform(-0.3, 0.3, size=n), pitch, forearm - pitch, rng.uniform(-0.6, 0.6, size=n)], axis=1
    )
    assert (q >= LOWER).all() and (q <= UPPER).all()
    return q


def biceps_near_the_front_edge(n: int, seed: int) -> np.ndarray:
    """Configurations with the shoulder pitched down past the hull's front edge (about −0.97 rad at yaw 0)."""
    low, high = np.array([-0.8, -1.3, -1.0, -1.6]), np.array([0.8, -0.8, 0.4, 1.6])
    return np.random.default_rng(seed).uniform(low, high, size=(n, len(JOINTS)))


@pytest.mark.parametrize(
    ("ground_z", "region"),
    [(GROUND, "anywhere"), (GROUND, "in_front"), (RAISED_GROUND, "anywhere")],
)
def test_no_false_negatives_against_mujoco(ground_z: float, region: str) -> None:
    q = random_configurations(300, seed=0) if region == "anywhere" else reaching_down_in_front(300, seed=8)
    guard = shield(ground_z=ground_z)
    kappa = guard.clearance(q64(*q)).numpy()
    hit = {"ground": 0, "vehicle": 0}
    for n, contacts in enumerate(mujoco_contacts(q, scene_xml(ground_z))):
        for other in hit:
            links = {link for link, what, _ in contacts if what == other}
            if links:
                hit[other] += 1
                assert kappa[n] < MARGIN, (q[n], other, links, kappa[n])
    terms = guard.clearance_terms(q64(*q))
    ground_only = int(((terms["ground"] < MARGIN) & (terms["vehicle"] >= MARGIN)).sum())
    print(
        f"fk_box_clearance, ground at {ground_z:.2f} m, {region}: of 300 configurations MuJoCo puts "
        f"{hit['ground']} into the ground and {hit['vehicle']} into the vehicle, all with κ < margin; "
        f"the shield rejects {int((kappa < MARGIN).sum())}, {ground_only} by the ground alone"
    )
    assert hit["ground"] > 10
    if region == "anywhere":
        assert hit["vehicle"] > 50
    else:  # in front of the hull, the ground alone is in the way
        assert ground_only > 50


def test_no_false_negatives_for_the_biceps_against_the_hull() -> None:
    """The biceps cutting the hull's front edge (missed by corners and centres alone), shallow cuts too."""
    q = np.concatenate([random_configurations(300, seed=0), biceps_near_the_front_edge(300, seed=9)])
    kappa = shield().clearance(q64(*q)).numpy()
    depths, missed = [], []
    for n, contacts in enumerate(mujoco_contacts(q, scene_xml(GROUND))):
        biceps = [d for link, other, d in contacts if (link, other) == ("biceps", "vehicle")]
        if biceps:
            depths.append(min(biceps))
            if kappa[n] >= MARGIN:
                missed.append((q[n].round(3).tolist(), round(min(biceps), 3), round(float(kappa[n]), 3)))
    print(
        f"fk_box_clearance: {len(depths)} configurations with the biceps in the hull "
        f"({sum(d > -0.02 for d in depths)} less than 2 cm deep); missed (q, MuJoCo dist, κ): {missed}"
    )
    assert not missed
    assert len(depths) > 100 and sum(d > -0.02 for d in depths) > 3


def test_no_false_negatives_against_the_backend_model() -> None:
    """Against the reach-mode MJCF itself: the hull, the road-wheel treads, the ground and the self pairs.

    The treads are not in the shield's box: an arm link reaches them only through the padded hull box.
    """
    model = mujoco.MjModel.from_xml_string(mjcf.tracked_xml(M113(), "reach", 0.002))
    data = mujoco.MjData(model)
    address = [model.jnt_qposadr[model.joint(joint).id] for joint in JOINTS]
    arm_bodies = {model.body(link.name).id for link in LINKS}
    rng = np.random.default_rng(12)
    beside = rng.uniform([1.6, -1.3, -1.0, -1.6], [2.0, -0.3, 0.4, 1.6], size=(400, 4))  # turned back, down
    beside[:, 0] *= rng.choice([-1.0, 1.0], size=400)
    q = np.concatenate([random_configurations(600, seed=1), reaching_down_in_front(200, seed=2), beside])
    kappa = shield().clearance(q64(*q)).numpy()
    hit = {"hull": 0, "tread": 0, "ground": 0, "self": 0}
    for n, row in enumerate(q):
        data.qpos[address] = row
        mujoco.mj_forward(model, data)
        kinds = set()
        for contact in data.contact[: data.ncon]:
            if contact.dist >= 0:
                continue
            geoms = (contact.geom1, contact.geom2)
            others = [model.geom(g).name for g in geoms if model.geom_bodyid[g] not in arm_bodies]
            kinds.add(others[0].split("_")[0] if others else "self")
        for kind in kinds:
            hit[kind] += 1
            assert kappa[n] < MARGIN, (row, kind, kappa[n])
    print(f"fk_box_clearance against the reach model: configurations in contact {hit}, all with κ < margin")
    assert hit["hull"] > 100 and hit["ground"] > 20 and hit["tread"] > 10 and hit["self"] == 0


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
