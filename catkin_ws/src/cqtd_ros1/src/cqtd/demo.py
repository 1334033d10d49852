"""``make demo``: one transport across a terrain with a narrow alley and a low obstacle.

Generates a "straddle+alley" terrain (a gate with a low log the payload passes over between
the side-by-side robots, and an alley only passable in line), plans the transport with
``astar``, checks the plan by SPEC section 5, prints the figures and draws it. Exits 0 only
when the plan is valid.

    python -m cqtd.demo --out out/demo
"""

import argparse
import math
import os
import sys
from typing import List, Optional

import numpy as np

from cqtd.calibration import DEFAULT_CALIBRATION_DIR, TeamGeometry
from cqtd.checking.checker import check_plan
from cqtd.io.plan_file import write_plan_file
from cqtd.io.task_file import save_tasks
from cqtd.planning.astar import AStarPlanner
from cqtd.team.constraints import relative_yaw
from cqtd.team.kinematics import team_pose
from cqtd.terrain.generator import generate_tasks
from cqtd.viz.show import draw_plan


def main(argv: Optional[List[str]] = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="out/demo", help="folder for the task, plan and figure")
    ap.add_argument("--seed", type=int, default=7, help="terrain seed")
    ap.add_argument("--time-budget", type=float, default=30.0, help="s")
    ap.add_argument("--calibration", default=DEFAULT_CALIBRATION_DIR)
    args = ap.parse_args(argv)

    geom = TeamGeometry.load(args.calibration)
    emap, tasks = generate_tasks(args.seed, n_tasks=1, scenario="straddle+alley", geometry=geom)
    task = tasks[0]
    os.makedirs(args.out, exist_ok=True)
    task_path = os.path.join(args.out, "demo_tasks.npz")
    plan_path = os.path.join(args.out, "demo_plan.json")
    fig_path = os.path.join(args.out, "demo_plan.png")
    save_tasks(task_path, emap, tasks)
    print("terrain: seed %d, %s, %.0f x %.0f m at %.2f m -> %s"
          % (args.seed, task.scenario, emap.shape[1] * emap.resolution,
             emap.shape[0] * emap.resolution, emap.resolution, task_path))
    print("task: payload (%.2f, %.2f, %.0f deg) -> (%.2f, %.2f), %.1f m apart"
          % (task.start[0], task.start[1], math.degrees(task.start[2]), task.goal[0],
             task.goal[1], math.hypot(task.goal[0] - task.start[0], task.goal[1] - task.start[1])))

    planner = AStarPlanner(geom)
    result = planner.plan(emap, task, args.time_budget)
    write_plan_file(plan_path, planner.name, emap, geom, [result], [task.index])
    if not result.success or result.plan is None:
        print("planning FAILED after %.2f s: %s" % (result.planning_time_s, result.message))
        return 1
    check = check_plan(emap, geom, task, result.plan)
    pose = team_pose(emap, geom, result.plan.robots_xy, result.plan.robot_yaw)
    in_line = np.abs(np.abs(relative_yaw(pose.robot_yaw, pose.payload[:, 3])) - 0.5 * math.pi)
    print("plan: %d states, %.1f s of travel, planned in %.3f s (%d expansions)"
          % (len(result.plan), check.duration_s, result.planning_time_s,
             result.info.get("expansions", 0)))
    print("valid: %s%s" % (check.valid, "" if check.valid else " (" + "; ".join(check.reasons)
                                                               + ")"))
    print("planning time: %.3f s" % result.planning_time_s)
    print("path length: %.2f m (payload centre, 3-D)" % check.path_length_m)
    print("max mount-distance error: %.3f m" % check.max_distance_error_m)
    print("formation: %d of %d states in line (robots along the payload axis)"
          % (int((in_line < math.radians(10)).all(axis=1).sum()), len(result.plan)))
    draw_plan(fig_path, emap, geom, task, result.plan,
              "demo: %s, %.1f s, %.2f m" % (task.scenario, check.duration_s, check.path_length_m))
    print("wrote %s, %s" % (plan_path, fig_path))
    return 0 if check.valid else 1


if __name__ == "__main__":
    sys.exit(main())
