"""The `fk_box_clearance` shield: the NRD paper's FK box-SDF clearance check of an arm on a vehicle.

The arm comes from its MJCF (`model`, read by MuJoCo's compiler for the geometry and by Pinocchio for
the kinematics): its joints and their limits, and its links, the bodies carrying a box geom, each
box axis-aligned in its body frame. Forward kinematics (`abstractor.contracts.kinematics`) places the
links; the vehicle's axis-aligned box and the ground height come from params. Each box is sampled at its 8
corners, its centre and along its edges: an edge of length ℓ gets ⌈ℓ / edge_spacing⌉ − 1 evenly spaced
interior samples, so neighbouring samples along any edge are at most `edge_spacing` (default 0.1 m)
apart (191 points in all with the defaults; the paper samples corners and centres only). With the box
signed distance

    d(x; c, h) = ‖max(|x − c| − h, 0)‖₂ + min(maxᵢ(|xᵢ − cᵢ| − hᵢ), 0)

(negative inside, the Euclidean distance outside), the clearance of a configuration is

    κ = min(κ_ground, κ_vehicle, κ_self),
    κ_ground  = min over all points of z − z_ground,
    κ_vehicle = min(min over the distal links' points (all but `mounted_links` and `proximal_links`)
                of d to the vehicle's axis-aligned box padded by `vehicle_pad`,
                min over the `proximal_links`' points of d to the vehicle box padded by
                p_b = max(edge_spacing / 2 − margin, 0)),
    κ_self    = min over ordered non-adjacent link pairs (i, j) of d of link i's points in link j's box,
                expressed in link j's frame (both orders of every pair).

A link and its parent body, and bodies welded together (no joint between them), are never checked
against each other. All of it is in the model's root frame; for the tracked vehicle's arm
(`specs/arm.yaml`) that is the arm base, the vehicle box is the hull and the ground the flat ground at
the design ride height, both seen from the arm mount (`plugins.tracked.m113.hull_in_arm_base`,
`ground_z_in_arm_base`: about 1.83 m below the arm base). `filter` holds the current setpoint when any of `checks` configurations on the straight
joint-space path to the (clipped) proposal has κ below `margin`; with `fallback: slide` it takes instead
the longest clear partial step that moves all joints but one, or a single joint, and with `fallback:
project` the clear candidate that goes farthest along the proposal among those, shortened steps and the
step projected onto the obstacle's tangent (still flagged rejected).

Why these choices for the tracked arm (checked against MuJoCo's contacts in tests/plugins/test_fk_shield.py):

- Only the shoulder (`mounted_links`) is not checked against the vehicle: it stands on the roof, inside the vehicle box
  by construction. The biceps starts 0.35 m above the roof (0.29 m with its box), above the padded box
  too, but padding it by the paper's 0.2 m would keep it 0.29 m clear of the hull's front edge and the
  tool could no longer reach down to the ground in front of the vehicle; it gets the thin pad p_b.
- No false negatives against the hull: when two boxes intersect and no corner of the hull lies inside
  the link's box, an edge of the link's box enters the hull; the nearest edge sample is at most
  edge_spacing / 2 from its deepest point, so κ_vehicle < margin whenever that point is more than
  edge_spacing / 2 − margin − pad deep, which p_b makes ≤ 0 for the biceps. The biceps (0.9 m from its
  joint) cannot reach a hull corner; a distal box can, but no point of a distal box is farther than
  0.1 m from its nearest edge sample, less than `vehicle_pad`. Corners and centres alone missed the
  biceps dipping into the hull's front edge (the points 0.9 m apart along it).
- The road-wheel treads beside and below the hull are not in the box: an arm link can only reach them
  through the padded hull box, so their contacts are caught as well (none missed over 200,000 random
  configurations of the backend's reach model).
- The ground is within reach: the tool gets down to about 0.14 m below it in front of the hull, and
  under the shield to about 0.07 m above it. The lowest point of a box is a corner, so κ_ground is
  exact.
- Within the joint limits no two non-adjacent links come closer than about 0.15 m, and the end
  effector is never farther than 0.2 m (a wrist length) from the forearm's box: 0.15 ≤ κ_self ≤ 0.2, so
  κ ≤ 0.2 m everywhere and the observation κ̂ ≤ 0.4.
"""

from __future__ import annotations

import itertools

import numpy as np
import torch
from pydantic import BaseModel

from abstractor import registry as reg
from abstractor.contracts.kinematics import KinematicTree, load_model, resolve_model_path
from abstractor.contracts.shield import Shield
from abstractor.errors import UsageError
from plugins.shields.box_geometry import arm_geometry, box_samples, box_sdf_min
from plugins.shields.clearance_kernel import CompiledTerms, KernelGeometry
from plugins.shields.fk_clearance_params import FkBoxClearanceParams


@reg.shields.register("fk_box_clearance", params=FkBoxClearanceParams)
class FkBoxClearance(Shield):
    """Arm safety shield: FK box-SDF clearance to the ground, the vehicle box and the arm's own links.

    Setpoints are the arm's joint angles in the model's joint order (rad), shape (batch, n joints).
    `clearance` is the raw κ (m, negative: in collision); `filter` clips proposals to the joint limits
    and holds the current setpoint where any configuration on the way has κ < `margin`.

    Attributes:
        samples: Every link's sample points in its own frame, link after link. Shape: (points, 3).
        links: The checked links (the model's bodies with a box geom), in the model's order.
        point_link: Index into `links` of each sample's link. Shape: (points,).
        pairs: The (link, box) name pairs of κ_self, both orders of every non-adjacent pair.
        proximal_pad: The padding of the vehicle box for `proximal_links`, max(edge_spacing/2 − margin, 0).

    Args:
        params: `FkBoxClearanceParams`.
    """

    def __init__(self, params: BaseModel) -> None:
        super().__init__(params)
        assert isinstance(params, FkBoxClearanceParams)
        geometry = arm_geometry(params.model)
        self.links = names = geometry.links
        unknown = sorted(set(params.mounted_links + params.proximal_links) - set(names))
        if unknown:
            raise UsageError(
                f"fk_box_clearance: links {unknown} are not bodies with a box geom ({', '.join(names)})"
            )
        self.joints = geometry.joints
        self.kinematics = KinematicTree(
            load_model(resolve_model_path(params.model)), names, joints=self.joints
        )
        center, half = geometry.box_center, geometry.box_half
        per_link = [box_samples(c, h, params.edge_spacing) for c, h in zip(center, half, strict=True)]
        self.samples = np.concatenate(per_link)
        self.point_link = np.repeat(np.arange(len(names)), [len(p) for p in per_link])
        bounds = np.cumsum([0, *(len(p) for p in per_link)])
        self._slices = [slice(int(a), int(b)) for a, b in itertools.pairwise(bounds)]
        self.proximal_pad = max(params.edge_spacing / 2 - params.margin, 0.0)
        lo, hi = np.array(params.vehicle_box_min), np.array(params.vehicle_box_max)
        pairs = [
            (i, j)
            for i, j in itertools.permutations(range(len(names)), 2)
            if frozenset((names[i], names[j])) not in geometry.adjacent
        ]
        self.pairs = tuple((names[i], names[j]) for i, j in pairs)
        # κ_self per box j: the points of every link i paired with j, as runs of consecutive links.
        self._self_boxes = sorted({j for _, j in pairs})
        self._self_points = {j: self._runs([i for i, jj in pairs if jj == j]) for j in self._self_boxes}
        excluded = {*params.mounted_links, *params.proximal_links}
        self._distal = self._runs([k for k, name in enumerate(names) if name not in excluded])
        self._proximal = self._runs([names.index(name) for name in params.proximal_links])
        self._constants64 = {
            "samples": torch.as_tensor(self.samples),  # (points, 3) in link frames
            "box_center": torch.as_tensor(center),
            "box_half": torch.as_tensor(half),
            "vehicle_center": torch.as_tensor((lo + hi) / 2),
            "distal_half": torch.as_tensor((hi - lo) / 2 + params.vehicle_pad),
            "proximal_half": torch.as_tensor((hi - lo) / 2 + self.proximal_pad),
            "lower": torch.as_tensor(geometry.lower, dtype=torch.float64),
            "upper": torch.as_tensor(geometry.upper, dtype=torch.float64),
        }
        self._cache: dict[tuple[torch.dtype, torch.device], dict[str, torch.Tensor]] = {}
        kinds = [0 if n in params.mounted_links else 1 if n in params.proximal_links else 2 for n in names]
        self.compiled: CompiledTerms | None = CompiledTerms(KernelGeometry(
            self.samples, self.point_link, np.array(kinds)[self.point_link], np.array([j for _, j in pairs]),
            np.array([self._slices[i].start for i, _ in pairs]), np.array([self._slices[i].stop for i, _ in pairs]),
            center, half, (lo + hi) / 2, (hi - lo) / 2 + self.proximal_pad, (hi - lo) / 2 + params.vehicle_pad,
            params.ground_z))  # fmt: skip
        """The CPU terms compiled (`clearance_kernel`); None: always the torch code."""

    def _runs(self, links: list[int]) -> list[slice]:
        """The sample points of `links` as slices of consecutive links (the points are stored link by link)."""
        runs: list[slice] = []
        for k in sorted(links):
            part = self._slices[k]
            if runs and runs[-1].stop == part.start:
                runs[-1] = slice(runs[-1].start, part.stop)
            else:
                runs.append(part)
        return runs

    def _constants(self, like: torch.Tensor) -> dict[str, torch.Tensor]:
        key = (like.dtype, like.device)
        if key not in self._cache:
            self._cache[key] = {
                k: v.to(dtype=like.dtype, device=like.device) for k, v in self._constants64.items()
            }
        return self._cache[key]

    def _check(self, q: torch.Tensor, what: str) -> None:
        if q.ndim != 2 or q.shape[1] != len(self.joints) or not q.is_floating_point():
            raise ValueError(
                f"fk_box_clearance: {what} must be a float tensor of shape (batch, {len(self.joints)}), "
                f"got {q.dtype} {tuple(q.shape)}"
            )

    def _slabs(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The sample points in the arm-base frame, coordinate-major (3, batch, points), and the link
        rotations (batch, 7, 3, 3) and origins (batch, 7, 3)."""
        self._check(q, "q")
        c = self._constants(q)
        pose = self.kinematics(q)  # the link frames
        points = torch.cat(
            [
                torch.einsum("bki,ni->kbn", pose.rotation[:, k], c["samples"][part])
                + pose.translation[:, k].T[:, :, None]
                for k, part in enumerate(self._slices)
            ],
            dim=2,
        )
        return points, pose.rotation, pose.translation

    def link_points(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The sample points and the link frames.

        Args:
            q: Joint angles (rad). Shape: (batch, 4).

        Returns:
            The points of `samples` in the arm-base frame, shape (batch, points, 3) (link after link, see
            `point_link`), and the link rotations (batch, 7, 3, 3) and origins (batch, 7, 3).
        """
        points, rotation, translation = self._slabs(q)
        return points.permute(1, 2, 0), rotation, translation

    def clearance_terms(self, setpoint: torch.Tensor) -> dict[str, torch.Tensor]:
        """κ_ground, κ_vehicle and κ_self (m), each of shape (batch,): compiled on a CPU outside autograd."""
        if self.compiled is not None and setpoint.device.type == "cpu" and not setpoint.requires_grad:
            self._check(setpoint, "q")
            pose = self.kinematics(setpoint)
            terms = self.compiled(pose.rotation, pose.translation)
            return {"ground": terms[:, 0], "vehicle": terms[:, 1], "self": terms[:, 2]}
        c = self._constants(setpoint)
        params = self.params
        assert isinstance(params, FkBoxClearanceParams)
        points, rotation, translation = self._slabs(setpoint)
        ground = points[2].amin(dim=1) - params.ground_z

        def in_vehicle_box(runs: list[slice], half: torch.Tensor) -> torch.Tensor:
            centre = c["vehicle_center"]
            x, y, z = (points[k] - centre[k] for k in range(3))
            return torch.stack([box_sdf_min((x[:, r], y[:, r], z[:, r]), half) for r in runs]).amin(dim=0)

        vehicle = torch.minimum(
            in_vehicle_box(self._distal, c["distal_half"]), in_vehicle_box(self._proximal, c["proximal_half"])
        )
        own = []
        for j in self._self_boxes:  # the 7 boxes: every point paired with box j, in box j's frame
            rotation_j = rotation[:, j]  # (batch, 3, 3), columns: box j's axes in the arm-base frame
            centre = translation[:, j] + rotation_j @ c["box_center"][j]  # (batch, 3)
            for run in self._self_points[j]:
                offset = [points[k][:, run] - centre[:, k, None] for k in range(3)]
                x, y, z = (
                    offset[0] * rotation_j[:, 0, m, None]
                    + offset[1] * rotation_j[:, 1, m, None]
                    + offset[2] * rotation_j[:, 2, m, None]
                    for m in range(3)
                )
                own.append(box_sdf_min((x, y, z), c["box_half"][j]))
        return {"ground": ground, "vehicle": vehicle, "self": torch.stack(own).amin(dim=0)}

    def clearance(self, setpoint: torch.Tensor) -> torch.Tensor:
        """Signed clearance κ of configurations (m; negative: in collision), not reduced by the margin.

        Args:
            setpoint: Joint angles (rad). Shape: (batch, 4).

        Returns:
            κ = min(κ_ground, κ_vehicle, κ_self) in `setpoint`'s dtype and on its device. Shape: (batch,).

        Raises:
            ValueError: `setpoint` is not a float tensor of shape (batch, 4).
        """
        terms = self.clearance_terms(setpoint)
        return torch.minimum(torch.minimum(terms["ground"], terms["vehicle"]), terms["self"])

    def observation(self, q: torch.Tensor) -> torch.Tensor:
        """The paper's clearance observation κ̂ = clip(κ, −1 m, 1 m) / 0.5 m. (batch, 4) → (batch,)."""
        return self.clearance(q).clamp(-1.0, 1.0) / 0.5

    def filter(self, current: torch.Tensor, proposed: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Accept the clipped proposal where the path to it is clear, hold `current` elsewhere.

        The proposal is clipped to the joint limits; the configurations current + (k/checks)·(clipped −
        current), k = 1..checks (the endpoint included), are checked, each as one batch.

        Args:
            current: The current setpoints (rad). Shape: (batch, 4).
            proposed: The proposed setpoints (rad). Shape: (batch, 4).

        Returns:
            The filtered setpoints, shape (batch, 4) (`current` itself, unclipped, where rejected), and the
            bool rejected flags, shape (batch,).

        Raises:
            ValueError: the shapes are not (batch, 4) alike.
        """
        self._check(current, "current")
        self._check(proposed, "proposed")
        if current.shape != proposed.shape:
            raise ValueError(
                f"fk_box_clearance: current {tuple(current.shape)} and proposed {tuple(proposed.shape)} differ"
            )
        params = self.params
        assert isinstance(params, FkBoxClearanceParams)
        proposed = proposed.to(current)
        c = self._constants(current)
        clipped = torch.maximum(torch.minimum(proposed, c["upper"]), c["lower"])
        step = clipped - current
        rejected = self._blocked(current, step)
        out = torch.where(rejected[:, None], current, clipped)
        if params.fallback != "hold" and bool(rejected.any()):  # one host sync, only in these modes
            rows = rejected.nonzero()[:, 0]
            out[rows] = self._slide(current[rows], step[rows], project=params.fallback == "project")
        return out, rejected

    def _blocked(self, current: torch.Tensor, step: torch.Tensor) -> torch.Tensor:
        """Whether any of `checks` configurations on the way from `current` by `step` has κ < margin.

        The endpoint is checked first and every later fraction only for the rows still clear, one batch
        per fraction; each row's clearance is computed alone, so the answer does not depend on the rest.
        """
        params = self.params
        assert isinstance(params, FkBoxClearanceParams)
        blocked = torch.zeros(current.shape[0], dtype=torch.bool, device=current.device)
        live = torch.arange(current.shape[0], device=current.device)
        for k in (params.checks, *range(1, params.checks)):
            hit = self.clearance(current[live] + (k / params.checks) * step[live]) < params.margin
            blocked[live[hit]] = True
            live = live[~hit]
            if live.numel() == 0:
                break
        return blocked

    def clearance_gradient(self, q: torch.Tensor, h: float = 1e-3) -> torch.Tensor:
        """∇κ with respect to the joint angles by central differences of step `h` (rad). (n, 4) → (n, 4).

        κ is a minimum over point-box distances, so this is the gradient of the term active at `q`
        (a one-sided mix where two terms tie within `h`). No autograd: it runs under inference mode.
        """
        n, joints = q.shape
        offsets = h * torch.eye(joints, dtype=q.dtype, device=q.device)  # (4, 4)
        probes = torch.cat([q[None] + offsets[:, None], q[None] - offsets[:, None]])  # (8, n, 4)
        kappa = self.clearance(probes.reshape(-1, joints)).reshape(2, joints, n)
        return ((kappa[0] - kappa[1]) / (2 * h)).T

    def _slide(self, current: torch.Tensor, step: torch.Tensor, project: bool = False) -> torch.Tensor:
        """The clear candidate step that goes farthest along `step` (the largest step·candidate / |step|).

        Candidates: the partial steps moving all joints but one, or one joint (for these the farthest is
        the longest); with `project` also step/2 and step/4, and the step less its component along the
        clearance gradient ĝ where it points into the obstacle (t = step − min(step·ĝ, 0)·ĝ), and
        t + 0.2·|step|·ĝ, each at full and half length. Shape: (n, 4) → (n, 4); `current` where no
        candidate is clear or none goes forward.
        """
        joints = current.shape[1]
        masks = [[float(j != i) for j in range(joints)] for i in range(joints)]  # all but joint i
        masks += [[float(j == i) for j in range(joints)] for i in range(joints)]  # joint i alone
        mask = torch.tensor(masks, dtype=step.dtype, device=step.device)  # (m, 4)
        candidates = [mask[:, None, :] * step[None]]  # (m, n, 4)
        if project:
            length = step.norm(dim=-1, keepdim=True)
            gradient = self.clearance_gradient(current)
            unit = gradient / gradient.norm(dim=-1, keepdim=True).clamp_min(1e-9)
            into = (step * unit).sum(dim=-1, keepdim=True).clamp_max(0.0)
            tangent = step - into * unit
            pushed = tangent + 0.2 * length * unit
            candidates.append(
                torch.stack([0.5 * step, 0.25 * step, tangent, 0.5 * tangent, pushed, 0.5 * pushed])
            )
        c = self._constants(current)
        partial = torch.cat(candidates)  # (m, n, 4)
        # Stay inside the joint limits (the masks and the shortened steps already do).
        partial = (
            torch.maximum(torch.minimum(current[None] + partial, c["upper"]), c["lower"]) - current[None]
        )
        forward = (partial * step[None]).sum(dim=-1)  # (m, n): |step| times the progress along it
        chosen, moved = self._farthest_clear(current, partial, forward)
        return torch.where(moved[:, None], current + chosen, current)

    def _farthest_clear(
        self, current: torch.Tensor, partial: torch.Tensor, forward: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Per row, the clear candidate of largest `forward` > 0 (the first of equals), and whether there is one.

        Candidates are checked in that order, a few ranks at a time and only for the rows still without
        one, so a row stops at its first clear candidate: the answer of checking all of them.
        Shapes: current (n, 4), partial (m, n, 4), forward (m, n) → (n, 4) (zero where none), (n,).
        """
        m, n, _ = partial.shape
        order = torch.sort(forward, dim=0, descending=True, stable=True).indices  # (m, n)
        chosen = torch.zeros_like(current)
        moved = torch.zeros(n, dtype=torch.bool, device=current.device)
        pending = torch.arange(n, device=current.device)
        start = 0
        for width in (1, 2, 4, m):  # ranks checked together: most rows stop at the first
            ranks = order[start : start + width, pending]  # (w, p)
            w = ranks.shape[0]
            if w == 0 or pending.numel() == 0:
                break
            rows = pending[None].expand(w, -1)
            ahead = forward[ranks, rows] > 0  # (w, p); no later rank goes forward once one does not
            clear = torch.zeros_like(ahead)
            at = ahead.nonzero(as_tuple=True)
            if at[0].numel():
                clear[at] = ~self._blocked(current[rows[at]], partial[ranks[at], rows[at]])
            found = clear.any(dim=0)
            first = clear.to(torch.uint8).argmax(dim=0)  # the best clear rank of each row in this chunk
            hits = found.nonzero()[:, 0]
            chosen[pending[hits]] = partial[ranks[first[hits], hits], pending[hits]]
            moved[pending[hits]] = True
            # Rows with a clear candidate, or with no candidate left going forward, are done.
            pending = pending[~found & ahead[-1]]
            start += w
        return chosen, moved
