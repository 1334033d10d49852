"""``cqtd``: the conditional diffusion planner (paper section III, upper and lower level).

One ``plan`` call:

1. **Condition.** The task frame (``trajectory.local_frame``: origin at the start payload
   centre, x along its yaw), the height window H cut from the map exactly as the dataset cut
   it (the checkpoint's ``condition``), the start and the goal in that frame.
2. **Route first** (with ``route_candidate``): the coarse 2-D route (below) decoded and
   re-timed as in 3 is checked before anything is sampled; valid with the margin of 4, it is
   the leg (``info["source"] = "route"``) and nothing is sampled for it.
   **Sample** a batch of ``candidates`` trajectories with DDIM (the height window encoded
   once for all) -- a ``warm_start`` share of them from the coarse 2-D route (below) noised
   to step ``warm_start_step`` (SDEdit), the rest from pure noise --
   (``schedule.conditional_sample``): the start pose and both start headings, and the goal
   position (and yaw when the goal has one), are pinned by inpainting; during the last
   ``guidance_steps`` steps the S_0 estimate is moved down the gradient of the
   differentiable SPEC 2 costs (``learning.guidance``: robot traversability, payload
   clearance, pitch, turn per segment; Eqs. 4, 7, 13).
3. **Decode and re-time** (the lower level): channels -> robots on the terrain by the closed
   chain (Eqs. 2-3 / 10-11, ``trajectory.channels_to_states``), stamps by the minimum-time
   parametrisation under both robots' anisotropic limits (Eqs. 5-6, 9, 12,
   ``team.timing.parametrise``).
4. **Select** the shortest candidate the SPEC 5 checker accepts -- the samples and, with
   ``route_candidate``, the coarse route itself (``info["source"] = "route"`` when it wins) --
   preferring one that stays valid with footprints and payload widened by ``margin_m`` (room
   for tracking error). ``info["sampled"]`` counts the trajectories sampled, all legs.
5. **Repair** (bounded): when none is valid -- or, with ``repair_for_margin``, none is valid
   with the margin -- the ``repair_candidates`` lowest-cost ones get ``repair_iters`` gradient
   steps on the same costs plus a smoothness term, endpoints held, and are checked again after
   each of ``repair_rounds`` shares of the steps (one valid with the margin ends the repair
   and wins; otherwise a candidate valid without the margin stays the answer, and without one
   the shortest valid repair after any share). Plans valid only without the margin graze
   obstacles and are the ones that touch them when driven.
6. **Fallback**: still nothing valid -> the search (``planning.margin_search``): ``astar``
   with the remaining budget, first on the geometry widened by each of ``fallback_margins_m``
   in turn (each search at most ``fallback_margin_share`` of what is left; its plan is still
   checked with the true geometry), then on the true one. With ``search: "parallel"`` (and
   ``"auto"`` on a machine with 4 or more cores) the search does not wait for the model: it
   runs from the start of the call in a worker process beside the sampler, and the first plan
   valid with the margin wins (the model's, and the search is killed; or the search's, and the
   model stops at its next stage); with neither, the model's plan valid without the margin
   is kept, else the search's. (In a daemonic process, such as a multiprocessing pool's
   worker, no process may be started: the search runs after; ``info["search"]`` says which.) So the planner is never slower than its search, and with the
   model winning, faster. The result's ``info["fallback"]`` says so (``"astar"``,
   with ``info["fallback_margin"]`` true when a widened search found it and
   ``info["fallback_margin_m"]`` its margin, 0 for the true geometry), and ``info["source"]``
   names what produced the returned plan (``"sample"``, ``"route"``, ``"repair"`` or
   ``"astar"``). The expert's plans are shortest paths that graze obstacles; with the margin
   the robots' tracking error (a few cm) no longer touches them when the plan is driven.

Goals farther than the window reaches are planned **receding-horizon**: a coarse 2-D route
(Dijkstra over the robot-clearance field at ``route_cell_m``) gives sub-goals at most
``reach_m`` apart; each leg is sampled from the previous leg's end state (free yaw at
sub-goals) and the legs are joined and re-timed as one plan.

The budget is a deadline: a leg finished after it ends the call without a plan ("time budget
spent"), and the fallback only runs with time left.

``CQTDPlanner(geometry)`` loads the model once (not planning time): ``models/cqtd`` of the
repository by default, or ``$CQTD_MODELS_DIR/cqtd``, or ``CQTDConfig.model_dir``.
"""

import contextlib
import math
import os
import threading
import time
from typing import Any, Dict, Iterator, List, Literal, Optional, Tuple

import numpy as np
import torch
from pydantic import Field, field_validator

from cqtd.calibration import TeamGeometry
from cqtd.checking.checker import check_plan
from cqtd.config import StrictModel
from cqtd.io.task_file import Task
from cqtd.learning.checkpoint import Checkpoint, load_checkpoint
from cqtd.learning.guidance import CostField, CostWeights, trajectory_cost
from cqtd.learning.schedule import Inpainting, conditional_sample, start_goal_pins
from cqtd.learning.trajectory import (Channel, LocalFrame, channels_to_states, height_window,
                                      local_frame, start_reference_z)
from cqtd.planning.base import Plan, PlanResult
from cqtd.planning.margin_search import MarginSearch, MarginSearchFactory
from cqtd.team.constraints import evaluate_states
from cqtd.team.timing import parametrise
from cqtd.terrain.elevation_map import ElevationMap

#: The shipped model, relative to the repository root.
DEFAULT_MODEL_DIR = os.path.abspath(os.path.join(
    os.path.dirname(__file__), "..", "..", "..", "..", "..", "..", "models", "cqtd"))


def default_model_dir() -> str:
    """``$CQTD_MODELS_DIR/cqtd`` when that variable is set, else the repository's models/cqtd."""
    env = os.environ.get("CQTD_MODELS_DIR")
    return os.path.join(env, "cqtd") if env else DEFAULT_MODEL_DIR


class CQTDConfig(StrictModel):
    """Sampling, selection, repair and fallback settings of the ``cqtd`` planner."""

    model_dir: Optional[str] = Field(None, description="checkpoint folder; None = the default")
    candidates: int = Field(8, ge=1, le=1024, description="trajectories sampled per window")
    inference_steps: Optional[int] = Field(None, ge=1, le=1000,
                                           description="DDIM steps; None: the model's own "
                                                       "(its schedule's num_inference_steps)")
    guidance_steps: int = Field(3, ge=0, le=1000, description="last steps with cost guidance")
    guidance_scale: float = Field(1.0, ge=0.0, description="normalised units per unit "
                                                           "gradient, per guided move")
    guidance_max_step_m: float = Field(0.05, gt=0.0, le=1.0,
                                       description="m (or unit-vector units), largest move "
                                                   "of one trajectory entry per guided move")
    guidance_iters: int = Field(2, ge=1, le=100, description="gradient steps per guided step")
    repair_candidates: int = Field(2, ge=0, le=1024, description="candidates repaired")
    repair_iters: int = Field(40, ge=0, le=10000, description="gradient steps per repair")
    repair_rounds: int = Field(4, ge=1, le=64,
                               description="the repair steps run in this many shares, the "
                                           "repaired candidates checked after each; one valid "
                                           "with the margin ends the repair")
    repair_step_m: float = Field(0.05, gt=0.0, le=1.0, description="m, Adam step of the repair")
    repair_for_margin: bool = Field(True, description="repair also when the valid candidates "
                                                      "all lack the margin: a repaired one "
                                                      "with it wins, else the valid one stays")
    smoothness: float = Field(2.0, ge=0.0, description="weight of the repair smoothness term")
    fallback: Literal["astar", "none"] = Field("astar", description="when nothing is valid")
    warm_start: float = Field(0.0, ge=0.0, le=1.0,
                              description="fraction of the candidates started from the noised "
                                          "coarse route instead of pure noise")
    warm_start_step: int = Field(60, ge=0, le=10000,
                                 description="diffusion step k the warm start enters at")
    route_candidate: bool = Field(True, description="check the coarse 2-D route itself "
                                                    "(straight where nothing is in the way) "
                                                    "first, as a candidate; valid with the "
                                                    "margin, nothing is sampled; chosen: "
                                                    "source 'route'")
    margin_m: float = Field(0.10, ge=0.0, le=0.5,
                            description="m added to footprints and payload width when "
                                        "preferring candidates: room for tracking error")
    fallback_margins_m: List[float] = Field(
        [0.10], max_length=8, description="m, the fallback searches the team widened by each "
                                          "of these in turn (largest first), then the true team")
    fallback_margin_share: float = Field(0.5, ge=0.0, le=1.0,
                                         description="share of the remaining budget each "
                                                     "widened fallback search may use")
    search: Literal["auto", "parallel", "after"] = Field(
        "auto", description="when the fallback search runs: 'after' the model found nothing "
                            "valid (in this process); 'parallel' from the start, in a worker "
                            "process beside the sampler, the first plan valid with the margin "
                            "winning; 'auto' = parallel on a machine with 4 or more cores")
    margin_checks: int = Field(3, ge=0, le=1024,
                               description="valid candidates checked with the margin at most")
    reach_fraction: float = Field(0.9, gt=0.1, le=1.0,
                                  description="legs reach at most this x window side")
    route_cell_m: float = Field(0.4, gt=0.05, le=5.0, description="m, coarse route grid")
    max_legs: int = Field(20, ge=1, le=1000, description="receding-horizon legs at most")
    seed: int = Field(0, ge=0, description="seeds the sampler (per task: seed + task index)")
    torch_threads: int = Field(0, ge=0, le=256, description="0 = leave torch's setting")
    onednn: bool = Field(False, description="oneDNN (mkldnn) convolutions while sampling; "
                                            "off: PyTorch's native CPU kernels, faster for "
                                            "this model's small 1-D convolutions")

    @field_validator("fallback_margins_m")
    @classmethod
    def _margins_in_range(cls, v: List[float]) -> List[float]:
        bad = [m for m in v if not 0.0 <= m <= 0.5]
        if bad:
            raise ValueError("fallback margins must be in [0, 0.5] m, got %s" % bad)
        return v


class _Leg:
    """One window's sampled trajectory: robots' xy [L, 2, 2], headings [L, 2] (map frame)."""

    def __init__(self, xy: np.ndarray, yaw: np.ndarray, source: str, roomy: bool) -> None:
        self.xy, self.yaw, self.source = xy, yaw, source
        self.roomy = roomy   # valid with the margin too


class _SearchWon(Exception):
    """The parallel search found a plan valid with the margin first: the model stops."""


class _Race:
    """The search in its worker process, driven from a thread while the model samples."""

    def __init__(self, worker, emap: ElevationMap, task: Task, budget: float) -> None:
        self.worker = worker
        self.result = None  # type: Optional[PlanResult]
        self.lock = threading.Lock()
        self.started = self.cancelled = False
        self.done = threading.Event()
        threading.Thread(target=self._run, args=(emap, task, budget), name="cqtd-search",
                         daemon=True).start()

    def _run(self, emap: ElevationMap, task: Task, budget: float) -> None:
        with self.lock:
            if self.cancelled:
                self.done.set()
                return
            self.started = True
        try:
            res = self.worker.plan(emap, task, budget)
        finally:
            self.done.set()
        with self.lock:
            self.result = res

    def won(self) -> bool:
        """Whether the search has a plan valid with the margin now."""
        r = self.result
        return r is not None and r.success and bool(r.info.get("fallback_margin"))

    def wait(self, timeout: float) -> Optional[PlanResult]:
        self.done.wait(max(0.0, timeout))
        with self.lock:
            return self.result

    def cancel(self) -> None:
        """No longer wanted: the worker is killed if it is still searching."""
        with self.lock:
            self.cancelled = True
            busy = self.started and not self.done.is_set()
        if busy:
            self.worker.abort()


class CQTDPlanner:
    """The diffusion planner; see the module docstring."""

    name = "cqtd"

    def __init__(self, geometry: TeamGeometry, config: Optional[CQTDConfig] = None,
                 checkpoint: Optional[Checkpoint] = None, clock=time.perf_counter) -> None:
        self.geom = geometry
        self.config = config or CQTDConfig()
        self.clock = clock
        if self.config.torch_threads:
            torch.set_num_threads(self.config.torch_threads)
        self.ckpt = checkpoint if checkpoint is not None else load_checkpoint(
            self.config.model_dir or default_model_dir())
        mc = self.ckpt.config.model
        self.horizon, self.channels = mc.horizon, mc.channels
        self.channel_names = list(mc.channel_names)
        missing = [n for n in ("x", "y", "cos_psi", "sin_psi") if n not in self.channel_names]
        if missing:
            raise ValueError("the model's channels %s lack %s" % (self.channel_names, missing))
        self.window_m = self.ckpt.config.condition.window_m
        self.weights = CostWeights()
        self._wide = geometry.widened(self.config.margin_m) if self.config.margin_m > 0 \
            else None
        self._search = MarginSearch(geometry, self.config.fallback_margins_m,
                                    self.config.fallback_margin_share, clock)
        self._race = None  # type: Optional[_Race]
        self._search_worker = None
        if self._parallel():  # started with the model (load time, not planning time)
            from cqtd.planning.worker import ProcessPlanner

            self._search_worker = ProcessPlanner(
                "astar", geometry, nice=0, kill_grace_s=0.5, factory=MarginSearchFactory(
                    list(self.config.fallback_margins_m), self.config.fallback_margin_share))
        # torch imports its compiler stack on the first optimizer built (~2 s): pay for it
        # here, at load time, not inside the first plan that needs a repair.
        torch.optim.Adam([torch.zeros(1, requires_grad=True)])

    # ------------------------------------------------------------------ public
    def plan(self, emap: ElevationMap, task: Task, time_budget_s: float) -> PlanResult:
        t0 = self.clock()
        info = {"candidates": self.config.candidates, "legs": 0}  # type: Dict[str, Any]
        race = None if self._search_worker is None else _Race(self._search_worker, emap, task,
                                                              time_budget_s)
        self._race = race
        try:
            plan, source, msg = self._plan(emap, task, t0, time_budget_s, info)
        except _SearchWon:
            plan, source, msg = None, "", "the search found a plan with the margin first"
        except (ValueError, RuntimeError) as err:  # a map or model problem: say it, never raise
            plan, source, msg = None, "", "cqtd failed: %s" % err
        finally:
            self._race = None
        roomy = bool(info.pop("roomy", False)) and plan is not None
        info["search"] = "parallel" if race is not None else "after"
        res = None  # type: Optional[PlanResult]
        if race is not None:
            if not roomy:  # the model has no plan with the margin: the search may
                res = race.wait(time_budget_s + self._search_worker.kill_grace_s
                                - (self.clock() - t0))
            race.cancel()
        elif plan is None and self.config.fallback == "astar":
            left = time_budget_s - (self.clock() - t0)
            if left > 0.0:
                res = self._search.plan(emap, task, left)
        if res is not None and res.success and res.plan is not None \
                and (plan is None or res.info.get("fallback_margin")):
            info["fallback"] = "astar"
            info["fallback_margin"] = bool(res.info.get("fallback_margin"))
            info["fallback_margin_m"] = float(res.info.get("fallback_margin_m", 0.0))
            plan, source = res.plan, "astar"
            msg = "no valid diffusion candidate with the margin (%s); astar fallback" % msg \
                if race is not None else "no valid diffusion candidate (%s); astar fallback" % msg
        elif res is not None and plan is None:
            info["fallback"] = "astar"
            msg = "%s; astar fallback failed: %s" % (msg, res.message)
        info["source"] = source
        elapsed = self.clock() - t0
        if plan is None:
            return PlanResult(False, None, elapsed, msg or "no valid plan", info)
        return PlanResult(True, plan, elapsed, msg if source == "astar" else "", info)

    def close(self) -> None:
        """Stop the parallel search's worker process (if any)."""
        if self._search_worker is not None:
            self._search_worker.close()
            self._search_worker = None

    # ------------------------------------------------------------------ internals
    def _parallel(self) -> bool:
        """Whether the search runs beside the model. Not in a daemonic process (a
        multiprocessing pool's worker, e.g. the benchmark's): it may not start one."""
        import multiprocessing

        if self.config.fallback != "astar" or self.config.search == "after" \
                or multiprocessing.current_process().daemon:
            return False
        return self.config.search == "parallel" or (os.cpu_count() or 1) >= 4

    def _astar(self, margin_m: float = 0.0):
        """The fallback ``astar`` on the team widened by ``margin_m`` (0: the true team)."""
        return self._search.planner(margin_m)

    def _check_race(self) -> None:
        if self._race is not None and self._race.won():
            raise _SearchWon()

    def _plan(self, emap: ElevationMap, task: Task, t0: float, budget: float,
              info: Dict[str, Any]) -> Tuple[Optional[Plan], str, str]:
        field = CostField(emap, self.geom)
        goals = self._subgoals(emap, field, task)
        info["legs"] = len(goals)
        start = np.array(task.start[:3], dtype=np.float64)
        headings = np.array(task.start_headings, dtype=np.float64)
        xy_parts, yaw_parts, sources = [], [], []  # type: List[np.ndarray], List[np.ndarray], List[str]
        gen = torch.Generator().manual_seed(self.config.seed * 100003 + int(task.index))
        for n, (goal, has_yaw) in enumerate(goals):
            leg = self._leg(emap, field, task, start, headings, goal, has_yaw, gen, t0, budget,
                            info)
            if leg is None:
                return None, "", "leg %d of %d: no valid candidate" % (n + 1, len(goals))
            if self.clock() - t0 > budget:  # a plan after the deadline is no answer in time
                return None, "", "time budget (%.3g s) spent at leg %d of %d" % (
                    budget, n + 1, len(goals))
            info["roomy"] = info.get("roomy", True) and leg.roomy
            self._check_race()
            xy_parts.append(leg.xy if n == 0 else leg.xy[1:])
            yaw_parts.append(leg.yaw if n == 0 else leg.yaw[1:])
            sources.append(leg.source)
            end_c = leg.xy[-1].mean(axis=0)
            d = leg.xy[-1, 1] - leg.xy[-1, 0]
            start = np.array([end_c[0], end_c[1], math.atan2(d[1], d[0])])
            headings = leg.yaw[-1]
        xy, yaw = np.concatenate(xy_parts), np.concatenate(yaw_parts)
        plan = Plan(parametrise(xy, yaw, self.geom.velocity_limits), xy, yaw)
        if len(goals) > 1 and not check_plan(emap, self.geom, task, plan).valid:
            return None, "", "the joined legs are not valid"
        for worst in ("repair", "route"):  # what the returned plan owes the least to the model
            if worst in sources:
                return plan, worst, ""
        return plan, "sample", ""

    def _leg(self, emap, field, task, start, headings, goal, has_yaw, gen, t0, budget, info
             ) -> Optional[_Leg]:
        frame = local_frame(start, (goal[0], goal[1], goal[2] if has_yaw else float("nan")))
        leg_task = _leg_task(task, start, headings, goal, has_yaw)
        # the coarse route, raw (L, C): a candidate itself, and the warm start's initial value
        route_raw = self._route_init(field, frame, headings, has_yaw) \
            if self.config.route_candidate or self.config.warm_start > 0 else None
        route = None  # type: Optional[Plan]
        if self.config.route_candidate:  # the cheapest candidate goes first
            route, clean, roomy = self._best_valid(emap, leg_task, self._decode(
                emap, frame, route_raw[None]))
            info["clean_samples"] = info.get("clean_samples", 0) + clean
            if roomy:  # valid with room for tracking error: nothing to sample for
                return _Leg(route.robots_xy, route.robot_yaw, "route", True)
        self._check_race()
        raw = self._sample(emap, field, frame, headings, has_yaw, gen, route_raw)  # (B, L, C)
        info["sampled"] = info.get("sampled", 0) + len(raw)
        best, clean, roomy = self._best_valid(emap, leg_task, self._decode(emap, frame, raw))
        info["clean_samples"] = info.get("clean_samples", 0) + clean
        if best is not None and roomy:
            return _Leg(best.robots_xy, best.robot_yaw, "sample", True)
        self._check_race()
        kept = None  # type: Optional[_Leg]  # valid without the room, while the repair looks
        if route is not None and (best is None or _length(route) < _length(best)):
            kept = _Leg(route.robots_xy, route.robot_yaw, "route", False)
        elif best is not None:
            kept = _Leg(best.robots_xy, best.robot_yaw, "sample", False)
        if kept is not None and not self.config.repair_for_margin:
            return kept
        if self.config.repair_candidates == 0 or self.config.repair_iters == 0:
            return kept
        if self.clock() - t0 > budget:
            return kept
        with torch.no_grad():
            cost = trajectory_cost(torch.from_numpy(raw).float(), field, frame, self.weights)
        order = np.argsort(cost.numpy())[:self.config.repair_candidates]
        best, roomy = None, False  # the repair in shares, checked after each
        for fixed in self._repair(field, frame, raw[order], has_yaw):
            found, clean, roomy = self._best_valid(emap, leg_task,
                                                   self._decode(emap, frame, fixed))
            info["clean_repairs"] = info.get("clean_repairs", 0) + clean
            if found is not None and (roomy or best is None or _length(found) < _length(best)):
                best = found
            if roomy or self.clock() - t0 > budget:
                break
            self._check_race()
        if best is not None and (roomy or kept is None):
            return _Leg(best.robots_xy, best.robot_yaw, "repair", roomy)
        return kept

    def _sample(self, emap, field, frame: LocalFrame, headings, has_yaw: bool,
                gen: torch.Generator, route_raw: Optional[np.ndarray]) -> np.ndarray:
        """``candidates`` raw trajectories (B, L, C), task frame; the warm-start share starts
        from ``route_raw`` (the coarse route, needed when ``warm_start`` > 0)."""
        ck, cfg, b = self.ckpt, self.config, self.config.candidates
        z_ref = start_reference_z(emap, self.geom, frame)
        if not math.isfinite(z_ref):
            raise ValueError("the terrain under the start is unknown")
        height = height_window(emap, frame, self.window_m, ck.config.model.map_size,
                               ck.config.condition.unknown_fill_m, z_ref)
        goal_local = np.nan_to_num(frame.goal_local, nan=0.0)
        goal4 = np.array([[goal_local[0], goal_local[1], goal_local[2], float(has_yaw)]])
        cond = ck.normalizer.normalize_condition(height[None], np.zeros((1, 3)), goal4)
        cond = {k: torch.from_numpy(v) for k, v in cond.items()}  # batch 1: encoded once
        inpaint = self._inpainting(headings - frame.origin[2], goal4, b)
        unnorm = ck.normalizer.unnormalize_traj

        def guidance(x0: torch.Tensor) -> torch.Tensor:
            return trajectory_cost(unnorm(x0), field, frame, self.weights)

        kwargs = dict(steps=cfg.inference_steps, generator=gen,
                      guidance=guidance if cfg.guidance_steps and cfg.guidance_scale > 0
                      else None,
                      guidance_scale=cfg.guidance_scale, guidance_steps=cfg.guidance_steps,
                      guidance_iters=cfg.guidance_iters,
                      guidance_max_step=cfg.guidance_max_step_m / torch.tensor(
                          ck.normalizer.traj.scale, dtype=torch.float32))
        n_warm = int(round(cfg.warm_start * b))
        parts = []
        with _onednn(cfg.onednn):
            if b - n_warm:
                parts.append(conditional_sample(
                    ck.model, cond, (b - n_warm, self.horizon, self.channels),
                    ck.schedule, inpaint=_rows(inpaint, b - n_warm), **kwargs))
            if n_warm:
                x_init = torch.from_numpy(np.asarray(ck.normalizer.normalize_traj(route_raw),
                                                     dtype=np.float32))
                parts.append(conditional_sample(
                    ck.model, cond, (n_warm, self.horizon, self.channels),
                    ck.schedule, inpaint=_rows(inpaint, n_warm),
                    x_init=x_init[None].expand(n_warm, -1, -1),
                    init_step=cfg.warm_start_step, **kwargs))
        x = torch.cat(parts)
        return np.asarray(unnorm(x).double().numpy())

    def _route_init(self, field, frame: LocalFrame, headings, has_yaw: bool) -> np.ndarray:
        """A raw (L, C) trajectory along the coarse route to the goal (task frame): positions
        uniform in arc length, payload yaw from the start's to the goal's (or kept), headings
        the start headings."""
        goal_local = np.nan_to_num(frame.goal_local, nan=0.0)
        start_xy = np.array(frame.origin[:2])
        goal_xy = frame.xy_to_map(np.array(goal_local[:2]))
        route = frame.xy_to_local(coarse_route(field, start_xy, goal_xy,
                                               self.config.route_cell_m))
        seg = np.linalg.norm(np.diff(route, axis=0), axis=1)
        s = np.concatenate([[0.0], np.cumsum(seg)])
        q = np.linspace(0.0, s[-1], self.horizon)
        out = np.zeros((self.horizon, self.channels))
        names = {n: i for i, n in enumerate(self.channel_names)}
        out[:, names["x"]] = np.interp(q, s, route[:, 0])
        out[:, names["y"]] = np.interp(q, s, route[:, 1])
        psi = np.linspace(0.0, float(goal_local[2]) if has_yaw else 0.0, self.horizon)
        local_h = np.asarray(headings, dtype=np.float64) - frame.origin[2]
        values = {"cos_psi": np.cos(psi), "sin_psi": np.sin(psi),
                  "cos_h1": np.cos(local_h[0]), "sin_h1": np.sin(local_h[0]),
                  "cos_h2": np.cos(local_h[1]), "sin_h2": np.sin(local_h[1])}
        for name, v in values.items():
            if name in names:
                out[:, names[name]] = v
        return out

    def _inpainting(self, local_headings: np.ndarray, goal4: np.ndarray, b: int) -> Inpainting:
        mask, values = start_goal_pins(np.zeros((b, 3)), np.repeat(goal4, b, axis=0),
                                       self.horizon, self.channel_names)
        index = {name: i for i, name in enumerate(self.channel_names)}
        for r, (c, s) in enumerate((("cos_h1", "sin_h1"), ("cos_h2", "sin_h2"))):
            if c in index and s in index:
                mask[:, 0, index[c]] = mask[:, 0, index[s]] = True
                values[:, 0, index[c]] = math.cos(local_headings[r])
                values[:, 0, index[s]] = math.sin(local_headings[r])
        norm = self.ckpt.normalizer.normalize_traj(values)
        return Inpainting(torch.from_numpy(mask), torch.from_numpy(np.asarray(norm, np.float32)))

    def _decode(self, emap: ElevationMap, frame: LocalFrame, raw: np.ndarray) -> List[Plan]:
        """The finite ones of raw trajectories (B, L, C), task frame, as timed plans (the
        closed chain solved for all B at once)."""
        b, n = raw.shape[:2]
        xy_all, yaw_all = channels_to_states(frame.to_map(raw).reshape(b * n, -1), self.geom,
                                             emap)
        plans = []
        for xy, yaw in zip(xy_all.reshape(b, n, 2, 2), yaw_all.reshape(b, n, 2)):
            if not (np.isfinite(xy).all() and np.isfinite(yaw).all()):
                continue
            plans.append(Plan(parametrise(xy, yaw, self.geom.velocity_limits), xy, yaw))
        return plans

    def _best_valid(self, emap, task: Task, plans: List[Plan]
                    ) -> Tuple[Optional[Plan], int, bool]:
        """The plan to return, how many candidates have all their L states valid, and whether
        the plan is valid with the margin too.

        The states themselves are checked first, in one batch (cheap); only candidates whose
        states all pass go to ``check_plan`` (every segment sampled), shortest first. Of the
        valid ones, the shortest that is also valid with footprints and payload widened by
        ``margin_m`` wins (room for tracking error when the plan is driven); without such a
        one, the shortest valid. The widened check goes first: the widened footprints cover
        the team's, so a plan valid with them is valid (one check instead of two).
        """
        if not plans:
            return None, 0, False
        xy = np.concatenate([p.robots_xy for p in plans])
        yaw = np.concatenate([p.robot_yaw for p in plans])
        knots = evaluate_states(emap, self.geom, xy, yaw).violations.reshape(len(plans), -1)
        clean = [i for i in range(len(plans)) if not knots[i].any()]
        first_valid = None
        tried_wide = 0  # valid candidates checked with the margin, at most margin_checks
        for _, i in sorted((_length(plans[i]), i) for i in clean):
            wide = self._wide is not None and tried_wide < self.config.margin_checks
            if wide and check_plan(emap, self._wide, task, plans[i]).valid:
                return plans[i], len(clean), True
            if first_valid is not None and not wide:
                break  # the shortest valid is known and no margin check is left
            if not check_plan(emap, self.geom, task, plans[i]).valid:
                continue
            if first_valid is None:
                first_valid = plans[i]
            if not wide:
                break
            tried_wide += 1
        return first_valid, len(clean), self._wide is None and first_valid is not None

    def _repair(self, field, frame, raw: np.ndarray, has_yaw: bool) -> Iterator[np.ndarray]:
        """Adam steps (``repair_step_m`` per element and step) on cost + smoothness, with the
        pinned start and goal entries held; the repaired batch is yielded after each of
        ``repair_rounds`` equal shares of the ``repair_iters`` steps (the caller checks it and
        may stop there)."""
        cfg = self.config
        fixed = torch.from_numpy(raw).float()
        pin = torch.zeros_like(fixed, dtype=torch.bool)
        pin[:, 0] = True
        pin[:, -1, [Channel.X, Channel.Y]] = True
        if has_yaw:
            pin[:, -1, [Channel.COS_PSI, Channel.SIN_PSI]] = True
        x = fixed.clone().requires_grad_(True)
        opt = torch.optim.Adam([x], lr=cfg.repair_step_m)
        for iters in _shares(cfg.repair_iters, cfg.repair_rounds):
            for _ in range(iters):
                opt.zero_grad()
                cost = trajectory_cost(x, field, frame, self.weights)
                acc = x[:, 2:] - 2.0 * x[:, 1:-1] + x[:, :-2]
                cost = cost + cfg.smoothness * (acc ** 2).sum((1, 2))
                cost.sum().backward()
                opt.step()
                with torch.no_grad():
                    x.copy_(torch.where(pin, fixed, x))
            yield x.detach().double().numpy()

    def _subgoals(self, emap: ElevationMap, field: CostField, task: Task
                  ) -> List[Tuple[np.ndarray, bool]]:
        """(goal (x, y, psi), has_yaw) per leg; one leg when the goal is within reach."""
        goal = np.array([task.goal[0], task.goal[1],
                         task.goal[2] if task.goal_has_yaw else 0.0], dtype=np.float64)
        reach = self.config.reach_fraction * self.window_m
        start = np.asarray(task.start[:2], dtype=np.float64)
        if math.hypot(*(goal[:2] - start)) <= reach:
            return [(goal, bool(task.goal_has_yaw))]
        route = coarse_route(field, start, goal[:2], self.config.route_cell_m)
        out, last, run = [], start, 0.0
        for a, b in zip(route[:-1], route[1:]):
            run += math.hypot(*(b - a))
            if run >= reach or math.hypot(*(b - last)) >= reach:
                out.append((np.array([a[0], a[1], 0.0]), False))
                last, run = a, math.hypot(*(b - a))
            if len(out) >= self.config.max_legs - 1:
                break
        out.append((goal, bool(task.goal_has_yaw)))
        return out


@contextlib.contextmanager
def _onednn(enabled: bool) -> Iterator[None]:
    """oneDNN (mkldnn) CPU kernels on or off inside the block, torch's setting restored after.

    For this model's convolutions (batch 8, 8 to 256 channels, 16 to 64 steps) PyTorch's
    native kernels beat oneDNN's on one CPU thread (the denoiser ~13 % faster at batch 8).
    """
    before = torch.backends.mkldnn.enabled
    torch.backends.mkldnn.enabled = enabled
    try:
        yield
    finally:
        torch.backends.mkldnn.enabled = before


def _length(plan: Plan) -> float:
    """The payload centre's path length, m."""
    return float(np.linalg.norm(np.diff(plan.robots_xy.mean(axis=1), axis=0), axis=1).sum())


def _shares(total: int, rounds: int) -> List[int]:
    """``total`` split into at most ``rounds`` shares, as equal as can be, larger first:
    (40, 4) -> [10, 10, 10, 10], (7, 2) -> [4, 3], (2, 4) -> [1, 1]."""
    n = max(1, min(rounds, total))
    return [total // n + (1 if i < total % n else 0) for i in range(n)]


def _rows(value: Inpainting, n: int) -> Inpainting:
    """The first ``n`` rows of an ``Inpainting``."""
    return Inpainting(value.mask[:n], value.values[:n])


def _leg_task(task: Task, start, headings, goal, has_yaw: bool) -> Task:
    """The task of one receding-horizon leg (checked like a whole task)."""
    return Task(start=tuple(float(v) for v in start[:3]),
                goal=(float(goal[0]), float(goal[1]),
                      float(goal[2]) if has_yaw else float("nan")),
                start_headings=(float(headings[0]), float(headings[1])),
                index=task.index, scenario=task.scenario)


def coarse_route(field: CostField, start: np.ndarray, goal: np.ndarray, cell_m: float
                 ) -> np.ndarray:
    """A 2-D route [N, 2] (m, map frame) from start to goal over cells of ``cell_m`` whose
    robot clearance allows a robot (Dijkstra, 8-connected); the straight line when no route
    exists."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import dijkstra

    clear = field.clearance_m
    k = max(1, int(round(cell_m / field.resolution)))
    ny, nx = clear.shape[0] // k, clear.shape[1] // k
    if ny < 2 or nx < 2:
        return np.array([start, goal], dtype=np.float64)
    free = clear[:ny * k, :nx * k].reshape(ny, k, nx, k).max(axis=(1, 3)) >= 0.2
    res = field.resolution * k
    origin = field.origin - 0.5 * field.resolution + 0.5 * res

    def cell(p) -> Tuple[int, int]:
        return (int(np.clip(round((p[1] - origin[1]) / res), 0, ny - 1)),
                int(np.clip(round((p[0] - origin[0]) / res), 0, nx - 1)))
    si, gi = cell(start), cell(goal)
    free[si] = free[gi] = True
    idx = np.arange(ny * nx).reshape(ny, nx)
    rows, cols, w = [], [], []
    for di, dj in ((0, 1), (1, 0), (1, 1), (1, -1)):
        i0 = np.arange(ny - di)
        j0 = np.arange(max(0, -dj), nx - max(0, dj))
        a = idx[np.ix_(i0, j0)].ravel()
        b = idx[np.ix_(i0 + di, j0 + dj)].ravel()
        ok = free.ravel()[a] & free.ravel()[b]
        rows.append(a[ok])
        cols.append(b[ok])
        w.append(np.full(int(ok.sum()), math.hypot(di, dj)))
    r, c, ww = np.concatenate(rows), np.concatenate(cols), np.concatenate(w)
    graph = coo_matrix((np.concatenate([ww, ww]), (np.concatenate([r, c]),
                                                   np.concatenate([c, r]))),
                       shape=(ny * nx, ny * nx)).tocsr()
    dist, pred = dijkstra(graph, indices=int(idx[si]), return_predecessors=True)
    g = int(idx[gi])
    if not np.isfinite(dist[g]):
        return np.array([start, goal], dtype=np.float64)
    path = [g]
    while path[-1] != int(idx[si]):
        path.append(int(pred[path[-1]]))
    pts = [(origin[0] + (p % nx) * res, origin[1] + (p // nx) * res) for p in reversed(path)]
    return np.array([tuple(start)] + pts[1:-1] + [tuple(goal)], dtype=np.float64)
