"""``cqtd calibrate``: a robot's response fitted from a recorded calibration run.

    cqtd calibrate RUN.bag --robot go1_a [--measured ground_truth|odom/raw|pose] [--out FILE]

A calibration run (``python -m cqtd_ros1.calibration_run``, or any recording with the same
topics) holds the commands sent to CHAMP (``/<robot>/cmd_vel``), a measurement of the motion
(the body-frame twist of an ``Odometry`` topic, or an absolute pose differentiated), and the IMU
(``/<robot>/imu/data``). Fitted, with the robot's acceleration limits from its calibration
file (CHAMP's velocity smoother; the same model the simulated Go1 uses):

* **lag**: the time constant tau of dv/dt = clip((u - v) / tau, -a_max, a_max) from the
  commanded u to the legs' velocity v, one for all axes (a grid over tau, the least squares
  scale for each, the smallest residual);
* **velocity scale** per axis (vx, vy, wz): measured = scale x v (feet slip: < 1 against an
  external reference; leg odometry over-reports the same slip and reads ~1);
* **yaw-rate bias**: the IMU's mean yaw rate while the robot stands still (no command for at
  least ``rest_s``, the fitted legs still).

The result is the robot's calibration file with a ``dynamics`` section (``cqtd.calibration``
``Dynamics``: the values, the date, the bag, the method, the residuals) in place of any older
one, the rest of the file (and its comments) unchanged; and a plot of the fit beside it.
"""

import datetime
import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np

AXES = ("vx", "vy", "wz")
TAU_GRID = np.round(np.arange(0.02, 1.0001, 0.005), 4)


class CalibrationRunError(ValueError):
    """A bag that does not hold a usable calibration run, with the reason."""


@dataclass
class Run:
    """A calibration run's series: times (s) and values."""

    cmd_t: np.ndarray                 # [N]
    cmd: np.ndarray                   # [N, 3] vx, vy, wz as commanded
    meas_t: np.ndarray                # [M]
    meas: np.ndarray                  # [M, 3] body twist measured
    gyro_t: np.ndarray                # [K]
    gyro: np.ndarray                  # [K] yaw rate
    measured_from: str = ""


@dataclass
class Fit:
    time_constant: float
    velocity_scale: Dict[str, float]
    yaw_rate_bias: Optional[float]
    residual_rms: Dict[str, float]
    rest_samples: int
    measured_from: str
    model: Dict[str, np.ndarray] = field(default_factory=dict)   # for the plot


# ------------------------------------------------------------------ reading
def read_run(bag: str, robot: str, measured: str = "ground_truth") -> Run:
    """The run's series from a ROS 1 bag (rosbags; no ROS needed)."""
    from rosbags.highlevel import AnyReader

    ns = "/" + robot.strip("/")
    topics = {"cmd": ns + "/cmd_vel", "imu": ns + "/imu/data", "meas": ns + "/" + measured}
    got: Dict[str, list] = {k: [] for k in topics}
    try:
        with AnyReader([Path(bag)]) as reader:
            conns = [c for c in reader.connections if c.topic in topics.values()]
            kinds = {v: k for k, v in topics.items()}
            for conn, stamp, raw in reader.messages(connections=conns):
                got[kinds[conn.topic]].append((stamp * 1e-9, reader.deserialize(
                    raw, conn.msgtype), conn.msgtype))
    except Exception as err:
        raise CalibrationRunError("%s: not a readable bag: %s" % (bag, err)) from err
    for k, name in topics.items():
        if len(got[k]) < 10:
            raise CalibrationRunError("%s: %d messages on %s (a calibration run needs the "
                                      "commands, the measurement and the IMU)"
                                      % (bag, len(got[k]), name))
    cmd_t = np.array([t for t, _, _ in got["cmd"]])
    cmd = np.array([[m.linear.x, m.linear.y, m.angular.z] for _, m, _ in got["cmd"]])
    gyro_t = np.array([t for t, _, _ in got["imu"]])
    gyro = np.array([m.angular_velocity.z for _, m, _ in got["imu"]])
    msgtype = got["meas"][0][2]
    if msgtype.endswith("Odometry"):
        meas_t = np.array([t for t, _, _ in got["meas"]])
        meas = np.array([[m.twist.twist.linear.x, m.twist.twist.linear.y,
                          m.twist.twist.angular.z] for _, m, _ in got["meas"]])
    elif msgtype.endswith("PoseWithCovarianceStamped") or msgtype.endswith("PoseStamped"):
        meas_t, meas = _twist_from_poses(got["meas"])
    else:
        raise CalibrationRunError("%s: %s is a %s; the measurement must be an Odometry or a "
                                  "pose" % (bag, topics["meas"], msgtype))
    return Run(cmd_t, cmd, meas_t, meas, gyro_t, gyro, topics["meas"])


def _twist_from_poses(series, window_s: float = 0.3) -> Tuple[np.ndarray, np.ndarray]:
    """Body twist from poses by central differences over ``window_s`` (an absolute pose is
    noisy: at 10 Hz with 2 cm noise, neighbouring samples would give 0.3 m/s of noise)."""
    t = np.array([s[0] for s in series])
    pose = [s[1].pose.pose if hasattr(s[1].pose, "pose") else s[1].pose for s in series]
    xy = np.array([[p.position.x, p.position.y] for p in pose])
    yaw = np.unwrap(np.array([2.0 * math.atan2(p.orientation.z, p.orientation.w)
                              for p in pose]))
    lo = np.searchsorted(t, t - 0.5 * window_s)
    hi = np.clip(np.searchsorted(t, t + 0.5 * window_s, side="right") - 1, 0, len(t) - 1)
    keep = (hi > lo) & (t - t[0] >= 0.5 * window_s) & (t[-1] - t >= 0.5 * window_s)
    lo, hi, tm = lo[keep], hi[keep], t[keep]
    dt = t[hi] - t[lo]
    v_world = (xy[hi] - xy[lo]) / dt[:, None]
    w = (yaw[hi] - yaw[lo]) / dt
    ym = yaw[keep]
    c, s = np.cos(ym), np.sin(ym)
    vx = c * v_world[:, 0] + s * v_world[:, 1]
    vy = -s * v_world[:, 0] + c * v_world[:, 1]
    return tm, np.stack([vx, vy, w], axis=1)


# ------------------------------------------------------------------ fitting
def simulate(cmd_t: np.ndarray, cmd: np.ndarray, t_out: np.ndarray, taus: Sequence[float],
             a_max: Sequence[float], dt: float = 0.005) -> np.ndarray:
    """The legs' velocity [len(taus), len(t_out), 3] at ``t_out`` under the commands (held
    between messages), from rest: dv/dt = clip((u - v) / tau, -a_max, a_max), integrated in
    steps of ``dt`` for every tau at once."""
    t0 = min(cmd_t[0], t_out[0])
    grid = np.arange(t0, t_out[-1] + dt, dt)
    idx = np.clip(np.searchsorted(cmd_t, grid, side="right") - 1, 0, len(cmd_t) - 1)
    u = np.where((grid >= cmd_t[0])[:, None], cmd[idx], 0.0)
    a = np.asarray(a_max, dtype=float)[None, :]
    tau = np.asarray(taus, dtype=float)[:, None]
    v = np.zeros((len(tau), 3))
    out = np.empty((len(grid), len(tau), 3))
    for k in range(len(grid)):
        out[k] = v
        v = v + np.clip((u[k][None, :] - v) / tau, -a, a) * dt
    pos = np.interp(t_out, grid, np.arange(len(grid)))   # fractional grid index of each t_out
    lo = np.floor(pos).astype(int)
    hi = np.minimum(lo + 1, len(grid) - 1)
    w = (pos - lo)[:, None, None]
    res = out[lo] * (1.0 - w) + out[hi] * w              # [len(t_out), len(taus), 3]
    return np.transpose(res, (1, 0, 2))


def fit_run(run: Run, a_max: Sequence[float], rest_s: float = 1.0,
            still: float = 0.02) -> Fit:
    """Fit lag, scales and gyro bias (see the module doc)."""
    moving = np.abs(run.cmd).max(axis=0) > 1e-3
    if not moving.any():
        raise CalibrationRunError("the run never commands any motion")
    best = None
    sims = simulate(run.cmd_t, run.cmd, run.meas_t, TAU_GRID, a_max)
    for tau, v in zip(TAU_GRID, sims):
        scale = np.ones(3)
        sse = 0.0
        for j in range(3):
            if not moving[j]:
                continue
            den = float(np.dot(v[:, j], v[:, j]))
            scale[j] = float(np.dot(v[:, j], run.meas[:, j]) / den) if den > 0 else 1.0
            sse += float(np.sum((run.meas[:, j] - scale[j] * v[:, j]) ** 2)) / \
                max(float(np.var(run.meas[:, j])), 1e-9)
        if best is None or sse < best[0]:
            best = (sse, float(tau), scale, v)
    _, tau, scale, v = best
    resid = {a: float(np.sqrt(np.mean((run.meas[:, j] - scale[j] * v[:, j]) ** 2)))
             for j, a in enumerate(AXES)}
    # the gyro at rest: no command for rest_s (the lag has settled), the fitted legs still
    last_cmd = _last_nonzero_before(run.cmd_t, run.cmd, run.gyro_t)
    legs = np.abs(simulate(run.cmd_t, run.cmd, run.gyro_t, [tau], a_max)[0]).max(axis=1)
    rest = (run.gyro_t - last_cmd >= rest_s) & (legs < still)
    bias = float(np.mean(run.gyro[rest])) if rest.sum() >= 20 else None
    return Fit(tau, {a: float(scale[j]) if moving[j] else 1.0 for j, a in enumerate(AXES)},
               bias, resid, int(rest.sum()), run.measured_from,
               {"t": run.meas_t, "measured": run.meas, "fitted": v * scale})


def _last_nonzero_before(cmd_t, cmd, t) -> np.ndarray:
    """For each time in ``t``, when the last non-zero command before it was sent (-inf: none)."""
    nz = np.abs(cmd).max(axis=1) > 1e-6
    times = np.where(nz, cmd_t, -np.inf)
    running = np.maximum.accumulate(times)
    idx = np.searchsorted(cmd_t, t, side="right") - 1
    out = np.where(idx >= 0, running[np.clip(idx, 0, None)], -np.inf)
    # a command still non-zero at t counts as now
    held = (idx >= 0) & nz[np.clip(idx, 0, None)]
    return np.where(held, t, out)


# ------------------------------------------------------------------ writing
def dynamics_yaml(fit: Fit, bag: str, when: Optional[str] = None) -> str:
    when = when or datetime.datetime.utcnow().strftime("%Y-%m-%d %H:%M UTC")
    s = fit.velocity_scale
    bias = "null" if fit.yaw_rate_bias is None else "%.5f" % fit.yaw_rate_bias
    return (
        "# The robot's response, fitted by `cqtd calibrate` (cqtd.calibration_fit). Optional.\n"
        "dynamics:\n"
        "  time_constant: %.3f   # s, first-order lag from command to leg velocity\n"
        "  velocity_scale: {vx: %.4f, vy: %.4f, wz: %.4f}   # measured / leg velocity\n"
        "  yaw_rate_bias: %s   # rad/s, the IMU's yaw rate at rest (null: no rest in the run)\n"
        "  fitted:\n"
        "    date: \"%s\"\n"
        "    bag: \"%s\"\n"
        "    method: \"first-order lag with the acceleration limits, least-squares scales, "
        "measured by %s; gyro mean over %d samples at rest\"\n"
        "    residual_rms: {vx: %.4f, vy: %.4f, wz: %.4f}\n"
        % (fit.time_constant, s["vx"], s["vy"], s["wz"], bias, when, os.path.abspath(bag),
           fit.measured_from, fit.rest_samples, fit.residual_rms["vx"], fit.residual_rms["vy"],
           fit.residual_rms["wz"]))


def with_dynamics(calibration_text: str, block: str) -> str:
    """The calibration file's text with ``block`` in place of its dynamics section (and the
    comment lines just above it), or appended."""
    lines = calibration_text.rstrip("\n").split("\n")
    start = next((i for i, l in enumerate(lines) if re.match(r"^dynamics\s*:", l)), None)
    if start is None:
        return "\n".join(lines) + "\n\n" + block
    end = start + 1
    while end < len(lines) and (lines[end].startswith((" ", "\t")) or not lines[end].strip()):
        end += 1
    while start > 0 and lines[start - 1].startswith("#"):
        start -= 1
    return "\n".join(lines[:start] + block.rstrip("\n").split("\n") + lines[end:]) + "\n"


def plot_fit(path: str, fit: Fit, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = fit.model["t"] - fit.model["t"][0]
    fig, axes = plt.subplots(3, 1, figsize=(9, 6.5), sharex=True)
    for j, (ax, name) in enumerate(zip(axes, AXES)):
        ax.plot(t, fit.model["measured"][:, j], lw=0.8, label="measured")
        ax.plot(t, fit.model["fitted"][:, j], lw=1.2, label="fitted")
        ax.set_ylabel("%s (scale %.3f)" % (name, fit.velocity_scale[name]))
    axes[0].legend(fontsize=8)
    axes[0].set_title("%s: tau %.3f s, yaw-rate bias %s" % (
        title, fit.time_constant, "-" if fit.yaw_rate_bias is None
        else "%.4f rad/s" % fit.yaw_rate_bias))
    axes[-1].set_xlabel("t (s)")
    fig.savefig(path, dpi=90, bbox_inches="tight")
    plt.close(fig)


def main(argv: Optional[List[str]] = None, calibration_dir: Optional[str] = None) -> int:
    import argparse

    from cqtd.calibration import DEFAULT_CALIBRATION_DIR, load_robot_calibration

    ap = argparse.ArgumentParser(prog="cqtd calibrate", description=__doc__.split("\n")[0])
    ap.add_argument("bag", help="the calibration run's bag")
    ap.add_argument("--robot", required=True, help="its namespace and calibration file name")
    ap.add_argument("--measured", default="ground_truth",
                    help="topic under the robot's namespace measuring its motion: an Odometry "
                         "(body twist) or a pose (differentiated); default ground_truth (sim); "
                         "on a robot: pose (motion capture) or odom/raw")
    ap.add_argument("--out", default=None, help="calibration file to write (default "
                    "<bag stem>.<robot>.yaml beside the bag; the plot beside it as .png)")
    args = ap.parse_args(argv)
    cal_dir = calibration_dir or DEFAULT_CALIBRATION_DIR
    src = os.path.join(cal_dir, args.robot + ".yaml")
    try:
        cal = load_robot_calibration(src)
        run = read_run(args.bag, args.robot, args.measured)
        a = cal.acceleration_limits
        fit = fit_run(run, (a.a_x_max, a.a_y_max, a.alpha_max))
    except (CalibrationRunError, OSError, ValueError) as err:
        print("cqtd calibrate: %s" % err)
        return 2
    out = args.out or os.path.splitext(args.bag)[0] + ".%s.yaml" % args.robot
    with open(src) as f:
        text = with_dynamics(f.read(), dynamics_yaml(fit, args.bag))
    with open(out + ".tmp", "w") as f:
        f.write(text)
    load_robot_calibration(out + ".tmp")          # what we write must load
    os.replace(out + ".tmp", out)
    png = os.path.splitext(out)[0] + ".png"
    plot_fit(png, fit, "%s from %s" % (args.robot, os.path.basename(args.bag)))
    print("%s: tau %.3f s; scale vx %.3f vy %.3f wz %.3f; yaw-rate bias %s (%d samples at "
          "rest); residual rms vx %.3f vy %.3f wz %.3f" % (
              args.robot, fit.time_constant, fit.velocity_scale["vx"], fit.velocity_scale["vy"],
              fit.velocity_scale["wz"], "none" if fit.yaw_rate_bias is None else
              "%.4f rad/s" % fit.yaw_rate_bias, fit.rest_samples, fit.residual_rms["vx"],
              fit.residual_rms["vy"], fit.residual_rms["wz"]))
    print("calibration: %s\nplot: %s" % (out, png))
    return 0
