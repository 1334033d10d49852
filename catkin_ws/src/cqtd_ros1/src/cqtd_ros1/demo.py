"""``make demo``: the simulated two-robot mission through the whole ROS graph.

Generates a terrain that needs both the alley (robots in line) and the low obstacle
(side-by-side straddle gate), launches ``sim.launch`` headless on it (two mock CHAMP Go1s,
bridges, EKFs, trackers, muxes, planner, payload monitor, trial logger), sends the transport
goal through the ``/team/transport`` action, waits, prints the figures, writes the trial bag,
its metadata and a picture, shuts everything down and exits 0 only on success.

    python -m cqtd_ros1.demo --out out/demo
"""

import argparse
import math
import os
import sys
from typing import List, Optional

from cqtd.calibration import default_geometry
from cqtd.io.task_file import save_tasks
from cqtd.terrain.generator import generate_tasks
from cqtd.viz.show import draw_plan
from cqtd_ros1.mission import run_mission

#: s, the demo goal's planning budget (see main: the sim graph shares this machine's CPU).
DEMO_TIME_BUDGET_S = 60.0


def main(argv: Optional[List[str]] = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="out/demo", help="folder for task, bag, metadata, figure")
    ap.add_argument("--seed", type=int, default=7, help="terrain seed")
    ap.add_argument("--timeout", type=float, default=400.0, help="s for the whole transport")
    args = ap.parse_args(argv)

    geom = default_geometry()
    emap, tasks = generate_tasks(args.seed, n_tasks=1, scenario="straddle+alley", geometry=geom)
    task = tasks[0]
    os.makedirs(args.out, exist_ok=True)
    task_path = os.path.join(args.out, "demo_tasks.npz")
    save_tasks(task_path, emap, tasks)
    print("terrain: seed %d, %s -> %s" % (args.seed, task.scenario, task_path))
    print("task: payload (%.2f, %.2f) -> (%.2f, %.2f), %.1f m apart"
          % (task.start[0], task.start[1], task.goal[0], task.goal[1],
             math.hypot(task.goal[0] - task.start[0], task.goal[1] - task.start[1])),
          flush=True)
    print("launching sim.launch (two mock Go1s + the team graph) ...", flush=True)
    # This machine runs the whole sim graph (two simulated robots, their EKFs, the bag recorder)
    # beside the planner: on 2 cores its search got ~25 % of a core (top, measured) and the
    # shipped 10 s budget ran out. The demo's goal gives it DEMO_TIME_BUDGET_S; a base station
    # that runs only the team nodes plans this task in ~2.5 s.
    report = run_mission(task_path, 0, args.out, timeout_s=args.timeout, trial_id="demo_trial",
                         time_budget_s=DEMO_TIME_BUDGET_S)
    print("success: %s (%s)" % (report.success, report.message))
    print("time: %.1f s" % report.duration_s)
    print("payload path length: %.2f m" % report.path_length_m)
    print("max mount-distance error: %.3f m true (sim), %.3f m from the fused poses"
          % (report.max_mount_error_true_m, report.max_mount_error_fused_m))
    print("safety events: %d%s" % (report.safety_events, "".join(
        "\n  - " + r for r in report.safety_reasons)))
    print("replans: %d" % report.replans)
    print("trial bag: %s (+ %s)" % (report.bag, report.bag[:-4] + ".json"))
    plan = _last_plan(report.bag)
    fig = os.path.join(args.out, "demo_mission.png")
    draw_plan(fig, emap, geom, task, plan, "sim mission: %s, %s" % (
        task.scenario, "reached" if report.success else "FAILED"), driven=report.driven_xy)
    print("picture: %s" % fig)
    try:
        from cqtd.trial_report import report_trial

        page, _ = report_trial(report.bag)
        print("trial report: %s (+ .json; `cqtd report %s` writes it again)" % (page, report.bag))
    except Exception as err:  # the mission's outcome stands; say why there is no report
        print("trial report: not written (%s)" % err)
    return 0 if report.success else 1


def _last_plan(bag_path: str):
    """The last /team/plan in the trial bag (None if there is none)."""
    import rosbag

    from cqtd_ros1.conversions import msg_to_plan
    plan = None
    try:
        with rosbag.Bag(bag_path) as bag:
            for _, msg, _ in bag.read_messages(topics=["/team/plan"]):
                plan = msg_to_plan(msg)
    except (OSError, ValueError, rosbag.ROSBagException) as err:
        print("(no plan from the bag: %s)" % err)
    return plan


if __name__ == "__main__":
    sys.exit(main())
