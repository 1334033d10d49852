"""A picture of a plan: the map with the robot and payload boxes, and the elevation profile."""

import math
from typing import Optional

import numpy as np

from cqtd.calibration import TeamGeometry
from cqtd.io.task_file import Task
from cqtd.planning.base import Plan
from cqtd.team.constraints import interpolate_segments
from cqtd.team.kinematics import team_pose
from cqtd.terrain.elevation_map import ElevationMap


def _box(ax, x, y, yaw, lo, hi, half_w, **style):
    c, s = math.cos(yaw), math.sin(yaw)
    lx = np.array([lo, hi, hi, lo, lo])
    ly = np.array([-half_w, -half_w, half_w, half_w, -half_w])
    ax.plot(x + c * lx - s * ly, y + s * lx + c * ly, **style)


def draw_plan(path: str, emap: ElevationMap, geom: TeamGeometry, task: Task,
              plan: Optional[Plan], title: str = "", boxes: int = 24,
              driven: Optional[np.ndarray] = None) -> None:
    """Write a PNG: top, the map with ~``boxes`` team snapshots along the plan (and, if given,
    the robots' ``driven`` paths [N, 2, 2], m); bottom, the
    terrain under the payload centre, the payload's bottom and the robots' heights versus the
    payload's path distance (m)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, ax2) = plt.subplots(2, 1, figsize=(8, 10.5),
                                  gridspec_kw={"height_ratios": [3, 1]})
    x0, x1, y0, y1 = emap.extent
    img = ax.imshow(np.ma.masked_invalid(emap.elevation), origin="lower",
                    extent=(x0, x1, y0, y1), cmap="terrain", interpolation="nearest")
    fig.colorbar(img, ax=ax, label="elevation (m)", shrink=0.8)
    ax.plot(task.start[0], task.start[1], "o", color="lime", ms=9, label="start")
    ax.plot(task.goal[0], task.goal[1], "*", color="red", ms=14, label="goal")
    if plan is not None and len(plan):
        pose = team_pose(emap, geom, plan.robots_xy, plan.robot_yaw)
        ax.plot(pose.payload[:, 0], pose.payload[:, 1], "-", color="k", lw=1.2,
                label="payload centre")
        # Snapshots evenly spaced in time (plans hold few states on straight stretches).
        ts = np.linspace(0.0, plan.duration, boxes) if plan.duration > 0 else [0.0]
        idx = np.clip(np.searchsorted(plan.times, ts), 0, len(plan) - 1)
        t_over = geom.overhang / geom.mount_distance
        for k in sorted(set(int(i) for i in idx)):
            for i, color in ((0, "tab:blue"), (1, "tab:orange")):
                _box(ax, pose.robots_xy[k, i, 0], pose.robots_xy[k, i, 1], pose.robot_yaw[k, i],
                     -0.5 * geom.footprint_length[i], 0.5 * geom.footprint_length[i],
                     0.5 * geom.footprint_width[i], color=color, lw=0.9)
            a = pose.robots_xy[k, 0]
            span = float(np.linalg.norm(pose.robots_xy[k, 1] - a))
            _box(ax, a[0], a[1], pose.payload[k, 3], -t_over * span, (1 + t_over) * span,
                 0.5 * geom.payload_width, color="k", lw=0.6, alpha=0.7)
        # Profile along the path at the checker's samples (<= 5 cm, <= 2 deg apart).
        if len(plan) > 1:
            _, sxy, syaw = interpolate_segments(plan.robots_xy[:-1], plan.robot_yaw[:-1],
                                                plan.robots_xy[1:], plan.robot_yaw[1:])
            sxy = np.concatenate([plan.robots_xy[:1], sxy])
            syaw = np.concatenate([plan.robot_yaw[:1], syaw])
        else:
            sxy, syaw = plan.robots_xy, plan.robot_yaw
        sp = team_pose(emap, geom, sxy, syaw)
        c = sp.payload[:, :2]
        dist = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(c, axis=0), axis=1))])
        ax2.plot(dist, emap.height_at(c[:, 0], c[:, 1]), color="saddlebrown",
                 label="terrain under payload centre")
        ax2.plot(dist, sp.payload[:, 2], color="k", label="payload bottom (centre)")
        ax2.plot(dist, sp.robot_z[:, 0], "--", color="tab:blue", label="robot 1 (terrain)")
        ax2.plot(dist, sp.robot_z[:, 1], "--", color="tab:orange", label="robot 2 (terrain)")
    if driven is not None and len(driven):
        # The robots' true positions [N, 2, 2] over an executed run (sim ground truth).
        for i, color in ((0, "tab:blue"), (1, "tab:orange")):
            ax.plot(driven[:, i, 0], driven[:, i, 1], ":", color=color, lw=1.5,
                    label="robot %d driven" % (i + 1))
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.legend(loc="upper right", fontsize=8)
    ax.set_title(title or "task %d" % task.index)
    ax2.set_xlabel("payload path (m)")
    ax2.set_ylabel("height (m)")
    if plan is not None and len(plan):
        ax2.legend(loc="best", fontsize=8)
    ax2.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
