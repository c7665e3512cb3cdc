"""The transfer of the `arm_reach` task: its batteries (`transfer_batteries`), the scene its figures draw
(`shield_scene`), what a step records (`episode_trace`), what one episode and one battery show
(`episode_summary`, `battery_summary`) and the tool paths figure (`paths_figure`), which `ArmReach`'s
`batteries`, `attach_shield`, `trace`, `summarize_episode`, `summarize_battery` and `figures` use. The
batteries: `goals` under the spec's shield, and the same goals (same seed, same envs) under the other
rejection rule, `goals_hold` (the paper's: hold the setpoint) or, when the spec's fallback already is
`hold`, `goals_project`; both share the summary columns.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from abstractor.contracts.kit import per_regime_summary, reach_episode_summary, reach_paths_figure
from abstractor.contracts.shield import Shield
from abstractor.contracts.task import Battery
from plugins.tasks.arm_reach_params import POSITION_OUTPUTS, ArmReachParams


def transfer_batteries(shield: Shield | None) -> tuple[Battery, ...]:
    """`goals` under the spec's shield, and the same goals under the other rejection rule.

    With a shield whose params have a `fallback` (`fk_box_clearance`), the second battery swaps it:
    `goals_hold` (the paper's rule: hold the setpoint) when the spec's fallback is not `hold`, else
    `goals_project`, so both rules are always measured. Without such a shield: `goals` only.

    Args:
        shield: The shield attached to the task, or None.
    """
    own = getattr(shield.params, "fallback", None) if shield is not None else None
    if own is None:
        return (Battery("goals"),)
    other = "project" if own == "hold" else "hold"
    return (Battery("goals"), Battery(f"goals_{other}", shield_overrides={"fallback": other}))


def shield_scene(shield: Shield) -> dict[str, Any]:
    """The shield's obstacle box ("box_min", "box_max") and "ground_z", where its params have them, for
    the figures."""
    params = getattr(shield, "params", None)
    box_min, box_max = getattr(params, "vehicle_box_min", None), getattr(params, "vehicle_box_max", None)
    ground_z = getattr(params, "ground_z", None)
    return {
        **({"box_min": list(box_min), "box_max": list(box_max)} if box_min and box_max else {}),
        **({"ground_z": float(ground_z)} if ground_z is not None else {}),
    }


def episode_trace(
    goal: torch.Tensor,
    tool: torch.Tensor,
    rejected: torch.Tensor,
    limit: torch.Tensor,
    contacts: torch.Tensor | None,
    device: torch.device,
) -> dict[str, torch.Tensor]:
    """Distance, goal and tool xyz, the rejected and joint-limit flags, and "contacts" where the
    provider has the raw signal `arm.contacts` (`ArmReach.trace`).

    Args:
        goal: Goal point per env (m). Shape: (num_envs, 3).
        tool: Tool position per env (m). Shape: (num_envs, 3).
        rejected: The shield rejected the last proposal. Shape: (num_envs,).
        limit: A joint is at its limit. Shape: (num_envs,).
        contacts: The provider's `arm.contacts` signal, or None. Shape: (num_envs,).
        device: Where the trace lives.

    Returns:
        The trace's values after one policy step. Shapes: (num_envs,).
    """
    out = {
        "distance": torch.linalg.vector_norm(goal - tool, dim=1),
        **{f"goal_{a}": goal[:, k] for k, a in enumerate(POSITION_OUTPUTS)},
        **{f"ee_{a}": tool[:, k] for k, a in enumerate(POSITION_OUTPUTS)},
        "rejected": rejected.float(),
        "limit": limit.float(),
    }
    if contacts is not None:
        out["contacts"] = contacts.to(device, torch.float32)
    return out


def episode_summary(
    p: ArmReachParams,
    dt: float,
    action_repeat: int,
    scene: dict[str, Any],
    trace: dict[str, np.ndarray],
    status: str,
) -> dict[str, Any]:
    """Success, distances, time to success, contacts, limit violations, rejections, the tool path.

    A contact (limit) counts when a step reports `arm.contacts` > 0 (a joint at its limit) or the
    simulator ended the episode for one ("ended: contact: …", "ended: joint limit: …").

    Args:
        p: The task's params.
        dt: Seconds per model step.
        action_repeat: Model steps per policy step.
        scene: The attached shield's scene (`shield_scene`), stored with the episode; empty: none.
        trace: The episode's trace (`ArmReach.trace`).
        status: How the episode ended (`Task.summarize_episode`).
    """
    distance = trace["distance"]
    ended = status.startswith("ended:")
    contact_steps = int((trace["contacts"][1:] > 0).sum()) if "contacts" in trace else 0
    if ended and "contact" in status:
        contact_steps = max(contact_steps, 1)
    limit_steps = int((trace["limit"][1:] > 0).sum())
    if ended and "limit" in status:
        limit_steps = max(limit_steps, 1)
    path = np.stack([trace[f"ee_{a}"] for a in POSITION_OUTPUTS], axis=1)
    goal = [trace[f"goal_{a}"][0] for a in POSITION_OUTPUTS]
    reach = reach_episode_summary(distance, p.success_radius, dt * action_repeat, path, goal)
    reach["success"] = reach.pop("reached")  # success: any step within the radius (the episode ends there)
    reach["time_to_success_s"] = reach.pop("time_to_reach_s")
    return {
        "status": status,
        **reach,
        "contact_steps": contact_steps,
        "limit_violations": limit_steps,
        "rejections": int(trace["rejected"][1:].sum()),
        **({"scene": scene} if scene else {}),
    }


def battery_summary(episodes: list[dict[str, Any]]) -> dict[str, dict[str, float]]:
    """Per regime: goals, successes and rate, medians of final / closest distance and time to success,
    total contact steps (``contacts``), limit violations and shield rejections."""
    medians = ("final_distance", "closest_distance", "time_to_success_s")
    sums = ("contact_steps", "limit_violations", "rejections")
    out = per_regime_summary(episodes, medians=medians, sums=sums)
    for row in out.values():
        row["contacts"] = row.pop("contact_steps")
    return out


def paths_figure(
    battery: str, episodes: list[dict[str, Any]], summary: dict[str, dict[str, float]], out: Path
) -> list[Path]:
    """Tool paths with their goals, side view (x–z) and top view (x–y); success green, failure red.

    The shield's obstacle box (grey) and ground (grey line), when the episodes carry them (`scene`),
    are drawn for orientation.
    """
    import matplotlib.pyplot as plt

    scene: dict[str, Any] = next((e["scene"] for e in episodes if e.get("scene")), {})

    def obstacles(axes: Sequence[Any]) -> None:
        if "box_min" in scene and "box_max" in scene:
            (x0, y0, z0), (x1, y1, z1) = scene["box_min"], scene["box_max"]
            for ax, (lo, hi) in zip(axes, (((x0, z0), (x1, z1)), ((x0, y0), (x1, y1))), strict=True):
                ax.add_patch(plt.Rectangle(lo, hi[0] - lo[0], hi[1] - lo[1], color="0.85", zorder=0))
        if scene.get("ground_z") is not None:
            axes[0].axhline(scene["ground_z"], color="0.5", linewidth=1.0, zorder=0)

    views = [(0, 2, "side", "x (m),z (m)"), (0, 1, "top", "x (m),y (m)")]
    path_png = Path(out) / f"{battery}_reach_paths.png"
    title = f"{battery}: tool paths to goals (x)"
    return [reach_paths_figure(path_png, title, episodes, summary, views, obstacles, size=(11, 4.8))]
