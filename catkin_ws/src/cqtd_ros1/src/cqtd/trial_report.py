"""``cqtd report``: a logged field trial as one self-contained HTML page and a JSON summary.

    cqtd report TRIAL [--out DIR]      TRIAL: <id>.json, <id>.bag (or a split of it), or a folder

A trial is what ``trial_logger_node`` writes: ``<id>.json`` (metadata, calibration, every
parameter, the trial's ``splits`` and ``gaps``) and its bags, read here with ``rosbags`` (no ROS
needed; message definitions come from the bags). A trial whose logger was SIGKILLed reads like
any other: its splits are read in order and its gaps shown. A folder gets one report per trial
and an ``index.html`` over them.

The summary: the goal's outcome, duration, the payload's path, each robot's tracking error,
the largest mount-distance error (the simulator's true ``/sim/mount_distance`` where the bag has
it, the fused ``/team/state`` otherwise, and which one it is), commanded velocities against the
calibration's limits, safety events (transitions, with reasons), teleop takeovers, plans
(planner, planning time, note), command loop rates, and the logging gaps. The page: the path
over the map (when the task/map file named in the parameters is readable), errors and
velocities over time, and the events on one timeline.
"""

import base64
import glob
import html
import io
import json
import math
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np

ACTION_STATES = {0: "PENDING", 1: "ACTIVE", 2: "PREEMPTED", 3: "SUCCEEDED", 4: "ABORTED",
                 5: "REJECTED", 6: "PREEMPTING", 7: "RECALLING", 8: "RECALLED", 9: "LOST"}
LEVELS = {0: "OK", 1: "SLOW", 2: "STOP"}


class TrialError(Exception):
    """A trial that cannot be read (no bag, no metadata, a broken file), with the reason."""


# ------------------------------------------------------------------- reading
@dataclass
class Trial:
    """A trial's metadata and its messages, by topic: lists of (t [s], message)."""

    trial_id: str
    meta: dict
    bags: List[str]
    notes: List[str] = field(default_factory=list)
    topics: Dict[str, List[Tuple[float, object]]] = field(default_factory=dict)

    def series(self, topic: str) -> List[Tuple[float, object]]:
        return self.topics.get(topic, [])

    @property
    def robots(self) -> List[str]:
        params = self.meta.get("params", {})
        team = params.get("team", {}) if isinstance(params, dict) else {}
        names = team.get("trial_logger", {}).get("robots") if isinstance(team, dict) else None
        return list(names or ["go1_a", "go1_b"])


def find_meta(path: str) -> str:
    """The metadata file of a trial given as its .json, a bag or a split of it."""
    if path.endswith(".json"):
        return path
    base = os.path.basename(path)
    for suffix in (".bag.active", ".bag"):
        if base.endswith(suffix):
            stem = base[: -len(suffix)]
            if ".split" in stem:
                stem = stem[: stem.rindex(".split")]
            return os.path.join(os.path.dirname(path), stem + ".json")
    return path + ".json"


def load_trial(path: str) -> Trial:
    """Read a trial (see ``find_meta``). A bag without metadata is read alone, with a note."""
    meta_path = find_meta(path)
    notes = []
    if os.path.exists(meta_path):
        try:
            with open(meta_path) as f:
                meta = json.load(f)
        except (OSError, ValueError) as err:
            raise TrialError("%s: unreadable metadata: %s" % (meta_path, err)) from err
        splits = meta.get("splits") or [{"index": 1, "bag": meta.get("bag", "")}]
        bags = []
        for s in splits:
            bag = _beside(s.get("bag", ""), meta_path)
            if os.path.exists(bag):
                bags.append(bag)
            elif os.path.exists(bag + ".active"):
                notes.append("split %s is still active (its recorder did not close it; "
                             "`rosbag reindex %s.active`, or start the trial's logger again)"
                             % (s.get("index"), bag))
            else:
                notes.append("split %s: %s is missing" % (s.get("index"), bag))
    elif path.endswith(".bag") and os.path.exists(path):
        meta, bags = {"trial_id": os.path.basename(path)[:-4]}, [path]
        notes.append("no metadata beside the bag (%s)" % meta_path)
    else:
        raise TrialError("%s: no trial here (no %s, no bag)" % (path, meta_path))
    if not bags:
        raise TrialError("%s: the trial has no readable bag (%s)" % (path, "; ".join(notes)))
    trial = Trial(meta.get("trial_id", os.path.basename(meta_path)[:-5]), meta, bags, notes)
    _read_bags(trial)
    return trial


def _beside(bag: str, meta_path: str) -> str:
    """A bag path from the metadata; where the folder moved, the same name beside it."""
    if os.path.exists(bag) or os.path.exists(bag + ".active"):
        return bag
    return os.path.join(os.path.dirname(os.path.abspath(meta_path)), os.path.basename(bag))


WANTED = ("/team/plan", "/team/safety", "/team/state", "/team/transport/result",
          "/team/transport/goal", "/sim/mount_distance")
ROBOT_WANTED = ("cmd_vel", "tracker/error", "mux/active", "ground_truth", "odometry/filtered")


def _read_bags(trial: Trial) -> None:
    from rosbags.highlevel import AnyReader

    wanted = set(WANTED) | {"/%s/%s" % (r, t) for r in trial.robots for t in ROBOT_WANTED}
    for bag in trial.bags:
        try:
            with AnyReader([Path(bag)]) as reader:
                conns = [c for c in reader.connections if c.topic in wanted]
                for conn, stamp, raw in reader.messages(connections=conns):
                    try:
                        msg = reader.deserialize(raw, conn.msgtype)
                    except Exception as err:  # one bad message: note it, read on
                        trial.notes.append("%s: a %s message does not decode: %s"
                                           % (bag, conn.topic, err))
                        continue
                    trial.topics.setdefault(conn.topic, []).append((stamp * 1e-9, msg))
        except Exception as err:  # a broken split: the others still report
            trial.notes.append("%s does not read: %s" % (bag, err))
    for s in trial.topics.values():
        s.sort(key=lambda x: x[0])


# ----------------------------------------------------------------- summary
def _geometry(meta: dict):
    """The team geometry of the trial's own calibration files (None if absent or invalid)."""
    from cqtd.calibration import TeamGeometry

    files = meta.get("calibration") or {}
    if "team.yaml" not in files:
        return None
    with tempfile.TemporaryDirectory() as d:
        for name, text in files.items():
            with open(os.path.join(d, name), "w") as f:
                f.write(text)
        try:
            return TeamGeometry.load(d)
        except Exception:  # the summary says the limits are unknown
            return None


def _stamp(msg) -> float:
    return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9


def _period_stats(times: Sequence[float], gaps: Sequence[Tuple[float, float]] = ()
                  ) -> Dict[str, Optional[float]]:
    """Rate and periods of a stream; intervals that span a logging gap (``gaps``: [from, to]
    in the same clock) are not the stream's and are left out."""
    t = np.asarray(times, dtype=float)
    dt = np.diff(t)
    if len(dt):
        keep = np.ones(len(dt), dtype=bool)
        for a, b in gaps:
            keep &= ~((t[:-1] <= b) & (t[1:] >= a))
        dt = dt[keep]
    if len(dt) < 2:
        return {"messages": len(times), "rate_hz": None, "period_p50_ms": None,
                "period_p99_ms": None, "period_max_ms": None}
    return {"messages": len(times), "rate_hz": float(len(dt) / dt.sum()),
            "period_p50_ms": float(np.median(dt) * 1e3),
            "period_p99_ms": float(np.percentile(dt, 99) * 1e3),
            "period_max_ms": float(dt.max() * 1e3)}


def summarize(trial: Trial) -> dict:
    """The trial's figures as plain JSON-able values (see the module doc)."""
    geom = _geometry(trial.meta)
    all_t = [t for s in trial.topics.values() for t, _ in s]
    t0, t1 = (min(all_t), max(all_t)) if all_t else (None, None)
    out: dict = {"trial_id": trial.trial_id, "revision": trial.meta.get("revision"),
                 "started_utc": trial.meta.get("started_utc"), "bags": trial.bags,
                 "notes": list(trial.notes), "span_s": (t1 - t0) if all_t else 0.0,
                 "start_s": t0}
    # the goal
    results = trial.series("/team/transport/result")
    goals = trial.series("/team/transport/goal")
    out["goals"] = len(goals)
    out["goal_sent_s"] = [t - t0 for t, _ in goals]
    if results:
        t, r = results[-1]
        out["outcome"] = {"state": ACTION_STATES.get(r.status.status, str(r.status.status)),
                          "success": bool(r.result.success), "message": r.result.message,
                          "duration_s": r.result.duration, "replans": r.result.replans,
                          "at_s": t - t0}
    else:
        out["outcome"] = {"state": "no result in the bag", "success": False, "message": "",
                          "duration_s": None}
    # the payload's path (fused)
    states = trial.series("/team/state")
    xy = np.array([[m.payload.x, m.payload.y] for _, m in states]) if states else np.zeros((0, 2))
    # of the fused payload centre, its noise included
    out["path_length_m"] = float(np.sum(np.linalg.norm(np.diff(xy, axis=0), axis=1))) \
        if len(xy) > 1 else 0.0
    # mount-distance error
    D = geom.mount_distance if geom is not None else None
    true = trial.series("/sim/mount_distance")
    if true and D is not None:
        out["mount_error"] = {"max_m": float(max(abs(m.data - D) for _, m in true)),
                              "source": "true (/sim/mount_distance)"}
    elif states:
        out["mount_error"] = {"max_m": float(max(abs(m.mount_distance_error)
                                                 for _, m in states)),
                              "source": "fused (/team/state)"}
    else:
        out["mount_error"] = {"max_m": None, "source": "none recorded"}
    # per robot
    gaps = [(g["from_s"], g["to_s"]) for g in trial.meta.get("gaps", [])
            if g.get("from_s") is not None and g.get("to_s") is not None]
    robots = {}
    for i, r in enumerate(trial.robots):
        err = [m.data for _, m in trial.series("/%s/tracker/error" % r)]
        cmd = trial.series("/%s/cmd_vel" % r)
        v = np.array([[m.linear.x, m.linear.y, m.angular.z] for _, m in cmd]) \
            if cmd else np.zeros((0, 3))
        lim = geom.velocity_limits[i].tolist() if geom is not None and i < 2 else None
        peak = np.abs(v).max(axis=0).tolist() if len(v) else [0.0, 0.0, 0.0]
        robots[r] = {
            "tracking_error_max_m": max(err) if err else None,
            "tracking_error_p50_m": float(np.median(err)) if err else None,
            "cmd_peak": dict(zip(("vx", "vy", "wz"), peak)),
            "limits": dict(zip(("vx", "vy", "wz"), lim)) if lim else None,
            "over_limit": (any(p > li * 1.001 for p, li in zip(peak, lim)) if lim else None),
            "cmd_vel": _period_stats([t for t, _ in cmd], gaps),
            "teleop_takeovers": _takeovers(trial.series("/%s/mux/active" % r), t0)}
        robots[r]["teleop_count"] = len(robots[r]["teleop_takeovers"])
    out["robots"] = robots
    # safety
    out["safety_events"] = _safety_events(trial.series("/team/safety"), t0)
    out["stops"] = sum(1 for e in out["safety_events"] if e["level"] == "STOP")
    # STOPs while a goal was under way (start-up and shutdown STOPs are not the mission's)
    g0 = out["goal_sent_s"][0] if out["goal_sent_s"] else None
    g1 = out["outcome"].get("at_s")
    out["stops_during_goal"] = sum(
        1 for e in out["safety_events"] if e["level"] == "STOP" and g0 is not None
        and e["at_s"] >= g0 and (g1 is None or e["at_s"] < g1))
    # plans
    plans = []
    for t, m in trial.series("/team/plan"):
        plans.append({"at_s": t - t0, "plan_id": m.plan_id, "planner": m.planner,
                      "planning_time_s": m.planning_time, "note": m.message})
    out["plans"] = plans
    out["replans"] = max(0, len(plans) - 1)
    # logging gaps
    out["splits"] = len(trial.meta.get("splits") or [1])
    out["gaps"] = [{"from_s": (g.get("from_s") or 0.0) - (t0 or 0.0),
                    "duration_s": g.get("duration_s"), "cause": g.get("cause")}
                   for g in trial.meta.get("gaps", [])]
    return out


def _takeovers(mux, t0) -> List[dict]:
    spans, start = [], None
    for t, m in mux:
        if m.data == "teleop" and start is None:
            start = t
        elif m.data != "teleop" and start is not None:
            spans.append({"from_s": start - t0, "to_s": t - t0})
            start = None
    if start is not None:
        spans.append({"from_s": start - t0, "to_s": None})
    return spans


def _safety_events(safety, t0) -> List[dict]:
    events, last = [], None
    for t, m in safety:
        key = (m.level, m.latched)
        if key != last:
            events.append({"at_s": t - t0, "level": LEVELS.get(m.level, str(m.level)),
                           "latched": bool(m.latched), "reasons": list(m.reasons)[:4]})
            last = key
    return events


# ------------------------------------------------------------------ figures
def _png(fig) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90, bbox_inches="tight")
    import matplotlib.pyplot as plt

    plt.close(fig)
    return base64.b64encode(buf.getvalue()).decode("ascii")


def _map_of(meta: dict):
    params = meta.get("params", {})
    for ns in ("team_planner", "payload_monitor"):
        path = (params.get("team", {}).get(ns, {}) or {}).get("map_file") \
            if isinstance(params.get("team"), dict) else None
        if path and os.path.exists(path):
            try:
                from cqtd.io.task_file import load_tasks

                return load_tasks(path).map
            except Exception:  # the page draws the path without the map
                return None
    return None


def figures(trial: Trial, summary: dict) -> Dict[str, str]:
    """base64 PNGs: path, errors, velocities, timeline."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t0 = summary["start_s"] or 0.0
    out = {}
    fig, ax = plt.subplots(figsize=(6.5, 6))
    emap = _map_of(trial.meta)
    if emap is not None:
        ax.imshow(np.ma.masked_invalid(emap.elevation), origin="lower", cmap="terrain",
                  extent=emap.extent)
    for t, m in trial.series("/team/plan")[-1:]:
        for poses, c in ((m.robot1, "tab:blue"), (m.robot2, "tab:orange")):
            ax.plot([p.x for p in poses], [p.y for p in poses], "--", color=c, lw=1,
                    label="last plan")
    for r, c in zip(trial.robots, ("tab:blue", "tab:orange")):
        gt = trial.series("/%s/ground_truth" % r) or trial.series("/%s/odometry/filtered" % r)
        if gt:
            ax.plot([m.pose.pose.position.x for _, m in gt],
                    [m.pose.pose.position.y for _, m in gt], color=c, lw=1.5,
                    label="%s driven" % r)
    st = trial.series("/team/state")
    if st:
        ax.plot([m.payload.x for _, m in st], [m.payload.y for _, m in st], "k", lw=1,
                label="payload (fused)")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7, loc="best")
    ax.set_title("path over the map" if emap is not None else "path (map file not found)")
    out["path"] = _png(fig)

    fig, ax = plt.subplots(figsize=(9, 3))
    for r in trial.robots:
        e = trial.series("/%s/tracker/error" % r)
        ax.plot([t - t0 for t, _ in e], [m.data for _, m in e], lw=1, label="%s tracking" % r)
    geom = _geometry(trial.meta)
    true = trial.series("/sim/mount_distance")
    if true and geom is not None:
        ax.plot([t - t0 for t, _ in true], [abs(m.data - geom.mount_distance) for _, m in true],
                "k", lw=1, label="mount-distance error (true)")
    if st:
        ax.plot([t - t0 for t, _ in st], [abs(m.mount_distance_error) for _, m in st], "k:",
                lw=1, label="mount-distance error (fused)")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("m")
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7)
    ax.set_title("errors")
    out["errors"] = _png(fig)

    fig, axes = plt.subplots(3, 1, figsize=(9, 5.5), sharex=True)
    for i, r in enumerate(trial.robots):
        cmd = trial.series("/%s/cmd_vel" % r)
        tt = [t - t0 for t, _ in cmd]
        for k, (name, get) in enumerate((("vx", lambda m: m.linear.x),
                                         ("vy", lambda m: m.linear.y),
                                         ("wz", lambda m: m.angular.z))):
            axes[k].plot(tt, [get(m) for _, m in cmd], lw=1, label=r)
            lim = (summary["robots"][r]["limits"] or {}).get(name)
            if lim:
                axes[k].axhline(lim, color="C%d" % i, ls=":", lw=0.8)
                axes[k].axhline(-lim, color="C%d" % i, ls=":", lw=0.8)
            axes[k].set_ylabel(name)
    if axes[0].get_legend_handles_labels()[0]:
        axes[0].legend(fontsize=7)
    axes[0].set_title("commands to CHAMP (cmd_vel) against the limits (dotted)")
    axes[-1].set_xlabel("t (s)")
    out["velocities"] = _png(fig)

    fig, ax = plt.subplots(figsize=(9, 2.2))
    saf = trial.series("/team/safety")
    ax.step([t - t0 for t, _ in saf], [m.level for _, m in saf], where="post", color="tab:red",
            lw=1, label="safety level (0 OK, 1 SLOW, 2 STOP)")
    for r in summary["robots"].values():
        for span in r["teleop_takeovers"]:
            ax.axvspan(span["from_s"], span["to_s"] if span["to_s"] is not None
                       else summary["span_s"], color="tab:purple", alpha=0.2)
    for p in summary["plans"]:
        ax.axvline(p["at_s"], color="tab:green", lw=0.8)
    for g in summary["goal_sent_s"]:
        ax.axvline(g, color="k", lw=1.2)
    if summary["outcome"].get("at_s") is not None:
        ax.axvline(summary["outcome"]["at_s"], color="k", ls="--", lw=1.2)
    for g in summary["gaps"]:
        ax.axvspan(g["from_s"], g["from_s"] + (g["duration_s"] or 0.0), color="grey", alpha=0.4)
    ax.set_yticks([0, 1, 2])
    ax.set_xlabel("t (s); black: goal sent, dashed: its result; green: plans; purple: teleop; "
                  "grey: logging gaps")
    ax.set_title("events")
    out["timeline"] = _png(fig)
    return out


# ------------------------------------------------------------------- writing
def _fmt(v, unit: str = "", digits: int = 3) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return ("%." + str(digits) + "f%s") % (v, unit)
    return "%s%s" % (v, unit)


def render_html(summary: dict, figs: Dict[str, str]) -> str:
    s, esc = summary, html.escape
    o = s["outcome"]
    rows = [("outcome", "%s%s" % (o["state"], (": " + o["message"]) if o["message"] else "")),
            ("duration", _fmt(o.get("duration_s"), " s", 1)),
            ("payload path (fused)", _fmt(s["path_length_m"], " m", 2)),
            ("max mount-distance error", "%s (%s)" % (_fmt(s["mount_error"]["max_m"], " m"),
                                                      s["mount_error"]["source"])),
            ("safety transitions / STOPs (during the goal)", "%d / %d (%d)" % (
                len(s["safety_events"]), s["stops"], s["stops_during_goal"])),
            ("plans (replans)", "%d (%d)" % (len(s["plans"]), s["replans"])),
            ("splits / logging gaps", "%d / %d" % (s["splits"], len(s["gaps"]))),
            ("revision", s.get("revision") or "-")]
    robot_rows = []
    for r, v in s["robots"].items():
        c, lim = v["cmd_peak"], v["limits"] or {}
        robot_rows.append(
            "<tr><td>%s</td><td>%s</td><td>%s</td><td>%s</td><td>%s</td><td>%s</td>"
            "<td>%s</td><td>%d</td></tr>" % (
                esc(r), _fmt(v["tracking_error_max_m"], " m"),
                " / ".join("%.2f (%s)" % (c[k], _fmt(lim.get(k), "", 2)) for k in
                           ("vx", "vy", "wz")),
                "OVER" if v["over_limit"] else "within",
                _fmt(v["cmd_vel"]["rate_hz"], " Hz", 1), _fmt(v["cmd_vel"]["period_p99_ms"],
                                                              " ms", 1),
                _fmt(v["cmd_vel"]["period_max_ms"], " ms", 1), v["teleop_count"]))
    ev = "".join("<tr><td>%.2f</td><td>%s%s</td><td>%s</td></tr>" % (
        e["at_s"], e["level"], " (latched)" if e["latched"] else "",
        esc("; ".join(e["reasons"]))) for e in s["safety_events"][:200])
    plans = "".join("<tr><td>%.2f</td><td>%s</td><td>%s</td><td>%s</td></tr>" % (
        p["at_s"], esc(p["planner"]), _fmt(p["planning_time_s"], " s", 2), esc(p["note"]))
        for p in s["plans"])
    gaps = "".join("<li>%.2f s after the start: %s s (%s)</li>" % (
        g["from_s"], _fmt(g["duration_s"], "", 2), esc(g["cause"] or "")) for g in s["gaps"])
    notes = "".join("<li>%s</li>" % esc(n) for n in s["notes"])
    img = "".join('<h2>%s</h2><img src="data:image/png;base64,%s">' % (k, v)
                  for k, v in figs.items())
    return """<!DOCTYPE html><html><head><meta charset="utf-8"><title>trial %(id)s</title>
<style>body{font-family:sans-serif;max-width:1000px;margin:1em auto}td,th{padding:2px 8px;
text-align:left;border-bottom:1px solid #ddd}table{border-collapse:collapse}img{max-width:100%%}
</style></head><body><h1>trial %(id)s</h1><p>started %(start)s UTC; bags: %(bags)s</p>
<table>%(rows)s</table>%(notes)s<h2>robots</h2><table><tr><th>robot</th><th>tracking error max
</th><th>peak |vx| / |vy| / |wz| (limit)</th><th>limits</th><th>cmd_vel rate</th><th>p99 period
</th><th>max period</th><th>teleop takeovers</th></tr>%(robots)s</table>
<h2>safety events</h2><table><tr><th>t (s)</th><th>level</th><th>reasons</th></tr>%(ev)s</table>
<h2>plans</h2><table><tr><th>t (s)</th><th>planner</th><th>planning time</th><th>note</th></tr>
%(plans)s</table><h2>logging gaps</h2><ul>%(gaps)s</ul>%(img)s</body></html>
""" % {"id": esc(s["trial_id"]), "start": esc(str(s.get("started_utc"))),
       "bags": esc(", ".join(os.path.basename(b) for b in s["bags"])),
       "rows": "".join("<tr><th>%s</th><td>%s</td></tr>" % (esc(k), esc(v)) for k, v in rows),
       "notes": ("<h2>notes</h2><ul>%s</ul>" % notes) if notes else "",
       "robots": "".join(robot_rows), "ev": ev or "<tr><td colspan=3>none</td></tr>",
       "plans": plans, "gaps": gaps or "<li>none</li>", "img": img}


def report_trial(path: str, out_dir: Optional[str] = None) -> Tuple[str, dict]:
    """Write ``<id>.report.html`` and ``<id>.report.json`` (beside the trial unless
    ``out_dir``); returns the HTML's path and the summary."""
    trial = load_trial(path)
    summary = summarize(trial)
    figs = figures(trial, summary)
    out_dir = out_dir or os.path.dirname(os.path.abspath(trial.bags[0]))
    os.makedirs(out_dir, exist_ok=True)
    stem = os.path.join(out_dir, trial.trial_id + ".report")
    with open(stem + ".json", "w") as f:
        json.dump(summary, f, indent=1, default=_jsonable)
    with open(stem + ".html", "w") as f:
        f.write(render_html(summary, figs))
    return stem + ".html", summary


def _jsonable(v):
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return str(v)


def report_folder(folder: str, out_dir: Optional[str] = None) -> Tuple[str, List[dict]]:
    """A report per trial in ``folder`` (each ``<id>.json`` with splits, or a lone bag) and
    ``index.html`` over them; returns the index path and the summaries (failures noted)."""
    out_dir = out_dir or folder
    metas = sorted(p for p in glob.glob(os.path.join(folder, "*.json"))
                   if not p.endswith(".report.json"))
    listed = {b for m in metas for b in _bags_named(m)}
    lone = sorted(b for b in glob.glob(os.path.join(folder, "*.bag")) if b not in listed
                  and not os.path.exists(find_meta(b)))
    rows, summaries = [], []
    for path in metas + lone:
        try:
            page, s = report_trial(path, out_dir)
        except Exception as err:  # one broken trial: the index says so, the rest report
            rows.append("<tr><td>%s</td><td colspan=6>not readable: %s</td></tr>"
                        % (html.escape(os.path.basename(path)), html.escape(str(err))))
            continue
        summaries.append(s)
        rows.append("<tr><td><a href=\"%s\">%s</a></td><td>%s</td><td>%s</td><td>%s</td>"
                    "<td>%d</td><td>%d</td></tr>" % (
                        html.escape(os.path.relpath(page, out_dir)), html.escape(s["trial_id"]),
                        html.escape(s["outcome"]["state"]),
                        _fmt(s["outcome"].get("duration_s"), " s", 1),
                        "%s (%s)" % (_fmt(s["mount_error"]["max_m"], " m"),
                                     s["mount_error"]["source"].split()[0]),
                        s["stops"], len(s["gaps"])))
    index = os.path.join(out_dir, "index.html")
    with open(index, "w") as f:
        f.write("<!DOCTYPE html><html><head><meta charset=\"utf-8\"><title>trials</title></head>"
                "<body><h1>trials in %s</h1><table><tr><th>trial</th><th>outcome</th>"
                "<th>duration</th><th>max mount error</th><th>STOPs</th><th>logging gaps</th>"
                "</tr>%s</table></body></html>\n" % (html.escape(folder), "".join(rows)))
    return index, summaries


def _bags_named(meta_path: str) -> List[str]:
    try:
        with open(meta_path) as f:
            meta = json.load(f)
    except (OSError, ValueError):
        return []
    return [_beside(s.get("bag", ""), meta_path) for s in meta.get("splits", [])] + \
        [_beside(meta.get("bag", ""), meta_path)]


def main(argv: Optional[List[str]] = None) -> int:
    import argparse

    ap = argparse.ArgumentParser(prog="cqtd report", description=__doc__.split("\n")[0])
    ap.add_argument("trial", help="<id>.json, a trial bag, or a folder of trials")
    ap.add_argument("--out", default=None, help="folder for the report (default: beside it)")
    args = ap.parse_args(argv)
    try:
        if os.path.isdir(args.trial):
            index, summaries = report_folder(args.trial, args.out)
            print("%d trial(s); index: %s" % (len(summaries), index))
            return 0 if summaries else 1
        page, s = report_trial(args.trial, args.out)
    except TrialError as err:
        print("cqtd report: %s" % err)
        return 2
    o = s["outcome"]
    print("trial %s: %s%s; %s; max mount-distance error %s (%s); %d STOP(s); %d plan(s); "
          "%d logging gap(s)" % (s["trial_id"], o["state"], (" (%s)" % o["message"])
                                 if o["message"] else "", _fmt(o.get("duration_s"), " s", 1),
                                 _fmt(s["mount_error"]["max_m"], " m"),
                                 s["mount_error"]["source"], s["stops"], len(s["plans"]),
                                 len(s["gaps"])))
    for n in s["notes"]:
        print("  note: " + n)
    print("report: %s (+ .json)" % page)
    return 0
