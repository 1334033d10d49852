"""The expert dataset the diffusion planner learns from (``cqtd dataset``).

For each terrain seed: ``generate_tasks``, plan every task with the expert ``AStarPlanner``,
keep the plans the checker (``check_plan``) accepts, and turn each into one *sample*. With
``expert_margin_m`` > 0 the expert first plans for the team widened by that margin
(``TeamGeometry.widened``: trajectories that keep room from obstacles, as the executed plans
need) and, where that finds nothing, for the true team; every plan is checked with the true
geometry. The manifest's figures count the ``margin`` plans.

=================  ======================  ==================================================
key                shape, dtype            meaning
=================  ======================  ==================================================
``height_map``     float32 [N, 2, W, W]    ``trajectory.height_window``: channel 0 terrain
                                           height minus ``z_ref`` (m; ``unknown_fill_m`` where
                                           unknown / off the map), channel 1 unknown mask
                                           (1 = unknown); W = ``window_cells`` cells over
                                           ``window_m`` m, in the task frame
``trajectory``     float32 [N, L, C]       ``plan_to_channels`` of the expert plan (L =
                                           ``horizon`` states uniform in time), task frame
``duration``       float32 [N]             the expert plan's duration, s
``start``          float64 [N, 3]          task start payload (x, y, psi), map frame
``start_headings`` float64 [N, 2]          robots' start headings, map frame, rad
``goal``           float64 [N, 3]          task goal (x, y, psi), map frame; psi 0 when free
``goal_local``     float32 [N, 3]          the goal in the task frame; psi 0 when free
``goal_has_yaw``   bool [N]                False: the goal's psi is free (NaN in the task)
``z_ref``          float32 [N]             m, mean terrain height under the robots at the start
``map_seed``       int64 [N]               terrain seed (decides the split)
``task_index``     int32 [N]               task's index on its map
``scenario``       str [N]                 the generator's scenario label (the family's name
                                           for a family map)
=================  ======================  ==================================================

Terrain families (``families``, ``cqtd dataset --families``): map seed s is drawn from the
family ``families[s % len(families)]`` (``cqtd.terrain.families``) instead of the plain
generator; with none (the default) the maps are the plain generator's.

Formats (``format``, ``cqtd dataset --format``): ``full`` writes the table above into each
shard. ``compact`` writes only what cannot be regenerated -- per sample ``trajectory`` as
float16 [N, L, C], ``duration`` float32, ``map_seed`` int32 and ``task_index`` int16 -- and
per map ``map_seeds`` int64 [M], ``map_families`` str [M] (the family, "" for the plain
generator), ``map_params`` str [M] (the family's drawn parameters, JSON) and ``map_hashes`` str
[M] (blake2b-64 of the map's elevation, origin and resolution). The map seed, the family and
the manifest's config are the generator's whole input, so ``load_shards`` regenerates each map
and its tasks bit-exactly (checked against the hash), recomputes the other keys exactly as
``map_samples`` does, and returns the full table: the same arrays as the ``full`` format but for
``trajectory``, which is the full one rounded to float16 (|error| <= 2^-11 of its magnitude:
under 8 mm on a 16 m window, 5e-4 on a cos/sin).

The task frame is ``trajectory.LocalFrame``: origin at the start payload centre, x along the
start payload yaw; so ``trajectory[:, 0]`` is (0, 0, 1, 0, ...) up to the robots' headings.

Files: ``out_dir/shard_<first_seed>_<k>.npz`` (shard k holds the samples of the map seeds
first_seed + k * maps_per_shard ... + maps_per_shard - 1, sorted by seed, then task) and
``out_dir/manifest.json`` (config, completed shards with their seeds and sample counts, split
rule, code revision, throughput of each run). Both are written atomically (tmp file +
``os.replace``), the manifest after each shard, so a killed run leaves only complete shards
behind and a rerun with the same config plans only the shards the manifest does not list.

Splits go by terrain seed: ``seed % validation_modulus == validation_residue`` -> validation,
else train. Seeds from ``TEST_FIRST_SEED`` (1,000,000: the benchmark's held-out maps) up are
the test split; the config refuses them, so this command never generates test maps.

Determinism: the shards' arrays depend only on the config, not on the worker count or
engine, as long as no search hits ``time_budget_s`` (the expert is deterministic; a search
that runs out of time depends on machine speed). The manifest counts both: ``timed_out``,
tasks left without a plan by the budget, and ``budget_hits``, every search that hit it (also a
widened-team search whose task then took the true team's plan).

Engines: ``local`` runs the maps in a ``multiprocessing`` pool of ``workers`` processes (in
this process for one worker); ``ray`` runs each map as a Ray task (``ray.remote``, one CPU,
retried on another worker if its worker dies), at most twice as many in flight as there are
workers, on a local Ray instance of ``workers`` CPUs or, given an address, on that cluster (by
default all of its CPUs). Either way the parent writes the shards, so a dataset started with
one engine can be finished with the other. On a cluster every node plans with its own install
of this package (the same revision as the driver's, which is what the manifest records).
"""

import itertools
import json
import math
import os
import time
from typing import Any, Dict, Iterator, List, Literal, Optional, Tuple

import numpy as np
from pydantic import Field, model_validator

from cqtd.benchmark import TEST_FIRST_SEED
from cqtd.config import StrictModel
from cqtd.io.atomic import replacing, write_text_atomic
from cqtd.learning.trajectory import (CHANNEL_NAMES, N_CHANNELS, height_window, local_frame,
                                      plan_to_channels, start_reference_z)

#: Format tag of ``manifest.json``.
MANIFEST_FORMAT = "cqtd-dataset/1"
#: Shard layouts (``DatasetConfig.format``).
FORMATS = ("full", "compact")
MANIFEST_NAME = "manifest.json"
SPLITS = ("train", "validation", "test")


class DatasetError(RuntimeError):
    """A dataset folder that cannot be resumed or read (other config, missing shard, ...)."""


class DatasetConfig(StrictModel):
    """What ``build_dataset`` generates; stored in the manifest (a rerun must match it)."""

    first_seed: int = Field(ge=0, description="first terrain seed")
    n_maps: int = Field(ge=1, description="maps: seeds first_seed .. first_seed + n_maps - 1")
    tasks_per_map: int = Field(default=10, ge=1, description="tasks generated per map")
    horizon: int = Field(default=64, ge=2, le=4096, description="L, states per trajectory")
    window_m: float = Field(default=16.0, gt=0.0, le=200.0,
                            description="m, side of the height window around the start-goal "
                                        "midpoint")
    window_cells: int = Field(default=64, ge=2, le=1024, description="W, cells per window side")
    unknown_fill_m: float = Field(default=0.0, ge=-10.0, le=10.0,
                                  description="m relative to z_ref, height written to unknown / "
                                              "off-map window cells (their mask channel is 1)")
    time_budget_s: float = Field(default=10.0, gt=0.0, le=3600.0,
                                 description="s, the expert's budget per task (per search)")
    expert_margin_m: float = Field(default=0.0, ge=0.0, le=0.5,
                                   description="m: the expert plans for footprints and payload "
                                               "this much wider first (0 = the true team only)")
    maps_per_shard: int = Field(default=10, ge=1,
                                description="map seeds per shard (samples per shard <= this x "
                                            "tasks_per_map)")
    validation_modulus: int = Field(default=10, ge=2)
    validation_residue: int = Field(default=9, ge=0,
                                    description="seed % validation_modulus == this -> validation")
    engine: Literal["local", "ray"] = Field(default="local",
                                            description="local: multiprocessing.Pool; ray: "
                                                        "Ray tasks (see the module docstring)")
    terrain: Dict[str, Any] = Field(default_factory=dict,
                                    description="TerrainConfig fields to override (JSON values;"
                                                " lists become tuples)")
    calibration_dir: Optional[str] = Field(default=None,
                                           description="team calibration folder; None = the "
                                                       "shipped calibration/")
    families: List[str] = Field(default_factory=list,
                                description="terrain families (cqtd.terrain.families); map "
                                            "seed s from families[s % len]; [] = the plain "
                                            "generator")
    format: Literal["full", "compact"] = Field(default="full",
                                               description="shard layout: full arrays, or "
                                                           "compact (see the module docstring)")

    @model_validator(mode="after")
    def _check(self) -> "DatasetConfig":
        if self.first_seed + self.n_maps > TEST_FIRST_SEED:
            raise ValueError("map seeds %d..%d reach the test split (seeds >= %d are held out "
                             "for the benchmark)" % (self.first_seed,
                                                     self.first_seed + self.n_maps - 1,
                                                     TEST_FIRST_SEED))
        if self.validation_residue >= self.validation_modulus:
            raise ValueError("validation_residue must be below validation_modulus")
        self.terrain_config()  # unknown keys / bad values fail here, not in a worker
        from cqtd.terrain.families import FAMILIES

        bad = [f for f in self.families if f not in FAMILIES]
        if bad:
            raise ValueError("unknown terrain families %s (choose from %s)"
                             % (", ".join(bad), ", ".join(FAMILIES)))
        return self

    def family_of(self, seed: int) -> str:
        """The terrain family of a map seed ("" for the plain generator)."""
        return self.families[seed % len(self.families)] if self.families else ""

    def terrain_config(self):
        """The ``TerrainConfig`` of the maps (its defaults with ``terrain`` overridden)."""
        from cqtd.terrain.generator import TerrainConfig

        try:
            return TerrainConfig(**{k: _tuples(v) for k, v in self.terrain.items()})
        except TypeError as err:
            raise ValueError("terrain: %s" % err) from err

    def split_of(self, seed: int) -> str:
        """The split ("train", "validation", "test") of a terrain seed."""
        return split_of(seed, self.validation_modulus, self.validation_residue)

    @property
    def n_shards(self) -> int:
        return (self.n_maps + self.maps_per_shard - 1) // self.maps_per_shard

    def shard_seeds(self, k: int) -> List[int]:
        """The map seeds of shard k."""
        lo = self.first_seed + k * self.maps_per_shard
        return list(range(lo, min(lo + self.maps_per_shard, self.first_seed + self.n_maps)))

    def shard_name(self, k: int) -> str:
        return "shard_%d_%d.npz" % (self.first_seed, k)

    def sample_key(self) -> Dict[str, Any]:
        """The config fields that decide the samples (all but the execution ``engine``)."""
        return self.model_dump(mode="json", exclude={"engine"})


def split_of(seed: int, modulus: int = 10, residue: int = 9) -> str:
    """The split of a terrain seed: test from ``TEST_FIRST_SEED``, else validation when
    ``seed % modulus == residue``, else train."""
    if seed >= TEST_FIRST_SEED:
        return "test"
    return "validation" if seed % modulus == residue else "train"


def _tuples(v: Any) -> Any:
    return tuple(_tuples(x) for x in v) if isinstance(v, (list, tuple)) else v


# ------------------------------------------------------------------------ one map (worker)
def _empty_samples(cfg: DatasetConfig) -> Dict[str, np.ndarray]:
    W, L = cfg.window_cells, cfg.horizon
    return {
        "height_map": np.zeros((0, 2, W, W), np.float32),
        "trajectory": np.zeros((0, L, N_CHANNELS), np.float32),
        "duration": np.zeros(0, np.float32),
        "start": np.zeros((0, 3)), "start_headings": np.zeros((0, 2)), "goal": np.zeros((0, 3)),
        "goal_local": np.zeros((0, 3), np.float32), "goal_has_yaw": np.zeros(0, bool),
        "z_ref": np.zeros(0, np.float32), "map_seed": np.zeros(0, np.int64),
        "task_index": np.zeros(0, np.int32), "scenario": np.zeros(0, "<U16"),
    }


def map_samples(seed: int, cfg: DatasetConfig) -> Tuple[Dict[str, np.ndarray], Dict[str, Any]]:
    """The samples of one terrain seed and its figures (tasks, planned, valid, times)."""
    from cqtd.calibration import DEFAULT_CALIBRATION_DIR, TeamGeometry
    from cqtd.checking.checker import check_plan
    from cqtd.planning.astar import AStarPlanner
    from cqtd.terrain.generator import TerrainGenerationError

    t0 = time.perf_counter()
    geom = TeamGeometry.load(cfg.calibration_dir or DEFAULT_CALIBRATION_DIR)
    stats: Dict[str, Any] = {"seed": seed, "tasks": 0, "planned": 0, "valid": 0, "margin": 0,
                             "timed_out": 0, "budget_hits": 0, "generation_failed": False,
                             "plan_s": 0.0}
    rows: List[Dict[str, Any]] = []
    try:
        emap, tasks, params = generate_map(seed, cfg, geom)
        stats["map_hash"] = map_hash(emap)
        stats["params"] = params
    except TerrainGenerationError:
        stats["generation_failed"] = True
        tasks = []
    # one planner per geometry and map: each keeps the map's C-space between tasks
    experts = [AStarPlanner(geom.widened(cfg.expert_margin_m))] if cfg.expert_margin_m > 0 \
        else []
    experts.append(AStarPlanner(geom))
    for task in tasks:
        stats["tasks"] += 1
        valid = False
        for n, planner in enumerate(experts):
            res = planner.plan(emap, task, cfg.time_budget_s)
            stats["plan_s"] += res.planning_time_s
            stats["budget_hits"] += "time budget" in res.message
            valid = res.success and check_plan(emap, geom, task, res.plan).valid
            if valid:
                break
        if not res.success:
            stats["timed_out"] += "time budget" in res.message
            continue
        stats["planned"] += 1
        if not valid:
            continue
        stats["valid"] += 1
        stats["margin"] += int(n < len(experts) - 1)
        frame = local_frame(task.start, task.goal)
        rows.append(_sample_row(emap, geom, cfg, seed, task,
                                plan_to_channels(frame.plan_to_local(res.plan), cfg.horizon),
                                res.plan.duration))
    stats["worker_s"] = time.perf_counter() - t0
    return _stack_rows(cfg, rows), stats


def generate_map(seed: int, cfg: DatasetConfig, geom) -> Tuple[Any, List[Any], str]:
    """The map, tasks and (JSON) family parameters of a map seed, as the dataset makes them:
    the seed's family (``family_of``) or the plain generator, on ``cfg.terrain_config()``.

    Raises:
        TerrainGenerationError: too few valid start/goal pairs.
    """
    from cqtd.terrain.generator import generate_tasks

    family = cfg.family_of(seed)
    if family:
        from cqtd.terrain.families import generate_family_tasks

        emap, tasks, draw = generate_family_tasks(family, seed, cfg.tasks_per_map,
                                                  cfg.terrain_config(), geom)
        return emap, tasks, json.dumps(draw.params, sort_keys=True, separators=(",", ":"))
    emap, tasks = generate_tasks(seed, cfg.terrain_config(), cfg.tasks_per_map, geometry=geom)
    return emap, tasks, "{}"


def map_hash(emap) -> str:
    """blake2b-64 (hex) of a map's elevation bytes (float32), origin and resolution."""
    import hashlib

    h = hashlib.blake2b(digest_size=8)
    h.update(np.ascontiguousarray(emap.elevation, dtype=np.float32).tobytes())
    h.update(np.asarray(emap.origin, dtype=np.float64).tobytes())
    h.update(np.float64(emap.resolution).tobytes())
    return h.hexdigest()


def _sample_row(emap, geom, cfg: DatasetConfig, seed: int, task, trajectory: np.ndarray,
                duration: float) -> Dict[str, Any]:
    """One sample's keys (the module docstring's table) from its task and trajectory."""
    frame = local_frame(task.start, task.goal)
    z_ref = start_reference_z(emap, geom, frame)
    return {
        "height_map": height_window(emap, frame, cfg.window_m, cfg.window_cells,
                                    cfg.unknown_fill_m, z_ref),
        "trajectory": trajectory, "duration": duration,
        "start": task.start, "start_headings": task.start_headings,
        "goal": np.nan_to_num(np.asarray(task.goal, dtype=np.float64), nan=0.0),
        "goal_local": np.nan_to_num(frame.goal_local, nan=0.0),
        "goal_has_yaw": task.goal_has_yaw, "z_ref": z_ref, "map_seed": seed,
        "task_index": task.index, "scenario": task.scenario,
    }


def _stack_rows(cfg: DatasetConfig, rows: List[Dict[str, Any]]) -> Dict[str, np.ndarray]:
    out = _empty_samples(cfg)
    if rows:
        out = {k: np.stack([np.asarray(r[k]) for r in rows]).astype(v.dtype)
               for k, v in out.items()}
    return out


def _map_job(job: Tuple[int, str]) -> Tuple[int, Dict[str, np.ndarray], Dict[str, Any]]:
    """Pool entry point: (seed, config JSON) -> (seed, samples, figures)."""
    seed, cfg_json = job
    samples, stats = map_samples(seed, DatasetConfig.model_validate_json(cfg_json))
    return seed, samples, stats


# ------------------------------------------------------------------------------- engines
class _ProcessPool:
    """``workers`` spawned processes (``multiprocessing``), or this process for one worker."""

    def __init__(self, workers: int):
        self.workers = workers
        self._pool = None
        if workers > 1:
            import multiprocessing

            self._pool = multiprocessing.get_context("spawn").Pool(processes=workers)

    def imap_unordered(self, fn, jobs, chunksize: int = 1) -> Iterator[Any]:
        if self._pool is None:
            return map(fn, jobs)
        return self._pool.imap_unordered(fn, jobs, chunksize=chunksize)

    def imap(self, fn, jobs) -> Iterator[Any]:
        """Results in the jobs' order."""
        if self._pool is None:
            return map(fn, jobs)
        return self._pool.imap(fn, jobs)

    def __enter__(self) -> "_ProcessPool":
        return self

    def __exit__(self, *exc) -> None:
        if self._pool is not None:
            self._pool.terminate()
            self._pool.join()


class _RayPool:
    """Ray tasks with the interface of ``Pool``: one task per job (``ray.remote``, one CPU,
    retried up to ``RAY_TASK_RETRIES`` times when its worker dies), at most ``2 x workers`` in
    flight, results in completion order. Joins the cluster at ``address`` (all its CPUs unless
    ``workers`` is given) or starts a local Ray instance of ``workers`` CPUs, and shuts down
    only a Ray it started itself."""

    def __init__(self, workers: Optional[int], address: Optional[str] = None):
        try:
            import ray
        except ImportError as err:
            raise DatasetError("engine 'ray' needs the ray package (pip install ray); it is "
                               "not installed: use engine 'local'") from err
        self._ray = ray
        self._started = False
        if not ray.is_initialized():
            if address:
                ray.init(address=address, log_to_driver=False)
            else:
                ray.init(num_cpus=max(1, int(workers or os.cpu_count() or 1)),
                         include_dashboard=False, log_to_driver=False)
            self._started = True
        cpus = int(ray.cluster_resources().get("CPU", 1))
        self.workers = max(1, int(workers)) if workers else max(1, cpus)
        self.address = address

    def imap_unordered(self, fn, jobs, chunksize: int = 1) -> Iterator[Any]:
        ray = self._ray
        remote = ray.remote(num_cpus=1, max_retries=RAY_TASK_RETRIES)(fn)
        todo = iter(jobs)
        pending = [remote.remote(job) for job in itertools.islice(todo, 2 * self.workers)]
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            for ref in done:
                yield ray.get(ref)
            pending.extend(remote.remote(job) for job in itertools.islice(todo, len(done)))

    def __enter__(self) -> "_RayPool":
        return self

    def __exit__(self, *exc) -> None:
        if self._started:
            self._ray.shutdown()


#: Times Ray reruns a map whose worker died before giving up on the run.
RAY_TASK_RETRIES = 3


def make_pool(engine: str, workers: Optional[int], ray_address: Optional[str] = None):
    """A context-managed pool with ``imap_unordered`` and ``workers`` (the processes or Ray
    CPUs it uses) for ``engine`` ("local" or "ray"); ``workers`` None = all CPUs (this
    machine's, or the Ray cluster's at ``ray_address``)."""
    if engine == "ray":
        return _RayPool(workers, ray_address)
    if engine != "local":
        raise DatasetError("unknown engine %r (local, ray)" % engine)
    if ray_address:
        raise DatasetError("a Ray address needs engine 'ray'")
    return _ProcessPool(max(1, int(workers or os.cpu_count() or 1)))


# ---------------------------------------------------------------------------- the writer
def _atomic_savez(path: str, arrays: Dict[str, np.ndarray]) -> None:
    with replacing(path, ".npz") as tmp:
        np.savez_compressed(tmp, **arrays)


def _atomic_json(path: str, obj: Any) -> None:
    write_text_atomic(path, json.dumps(obj, indent=1, sort_keys=False) + "\n")


def code_revision(start: Optional[str] = None) -> Optional[str]:
    """The commit of the repository holding ``start`` (default: this file) read from .git (no
    git process), or None where there is no repository. A worktree's ``.git`` is a file naming
    its git folder, whose ``commondir`` holds the refs."""
    d = os.path.abspath(start or os.path.dirname(os.path.abspath(__file__)))
    while True:
        git = os.path.join(d, ".git")
        if os.path.exists(git):
            break
        parent = os.path.dirname(d)
        if parent == d:
            return None
        d = parent
    try:
        if os.path.isfile(git):                       # a worktree: "gitdir: <folder>"
            with open(git) as f:
                line = f.read().strip()
            if not line.startswith("gitdir:"):
                return None
            git = os.path.join(d, line.split(":", 1)[1].strip())
        common = git
        if os.path.isfile(os.path.join(git, "commondir")):
            with open(os.path.join(git, "commondir")) as f:
                common = os.path.join(git, f.read().strip())
        with open(os.path.join(git, "HEAD")) as f:
            head = f.read().strip()
        if not head.startswith("ref:"):
            return head or None
        ref = head.split(":", 1)[1].strip()
        for folder in (git, common):
            path = os.path.join(folder, ref)
            if os.path.isfile(path):
                with open(path) as f:
                    return f.read().strip() or None
        packed = os.path.join(common, "packed-refs")
        if os.path.isfile(packed):
            with open(packed) as f:
                for line in f:
                    parts = line.split()
                    if len(parts) == 2 and parts[1] == ref:
                        return parts[0]
    except OSError:
        return None
    return None


def read_manifest(out_dir: str) -> Optional[Dict[str, Any]]:
    """The folder's manifest, or None when it has none."""
    path = os.path.join(out_dir, MANIFEST_NAME)
    if not os.path.isfile(path):
        return None
    try:
        with open(path) as f:
            m = json.load(f)
    except (OSError, ValueError) as err:
        raise DatasetError("%s: unreadable manifest (%s)" % (path, err)) from err
    if m.get("format") != MANIFEST_FORMAT:
        raise DatasetError("%s: not a %s manifest" % (path, MANIFEST_FORMAT))
    return m


def _new_manifest(cfg: DatasetConfig) -> Dict[str, Any]:
    return {
        "format": MANIFEST_FORMAT,
        "config": cfg.sample_key(),
        "channels": list(CHANNEL_NAMES),
        "frame": "task frame: origin at the start payload centre, x along the start payload "
                 "yaw psi0, y to its left; angles are map-frame angles minus psi0",
        "height_map": "[2, W, W]: 0 = terrain height - z_ref (m), unknown_fill_m where unknown;"
                      " 1 = unknown mask; rows along task-frame y, columns along x, centred on "
                      "the start-goal midpoint",
        "split_rule": "seed >= %d: test (never generated here); seed %% %d == %d: validation; "
                      "else train" % (TEST_FIRST_SEED, cfg.validation_modulus,
                                      cfg.validation_residue),
        "code_revision": code_revision(),
        "shards": [],
        "totals": {},
        "runs": [],
    }


def _stored_key(manifest: Dict[str, Any], config: DatasetConfig) -> Any:
    """The sample key of the manifest's config, validated (fields added since it was
    written take their defaults, so an old dataset still resumes); its raw config when it no
    longer validates (then it differs)."""
    try:
        return DatasetConfig.model_validate(dict(manifest["config"],
                                                 engine=config.engine)).sample_key()
    except (ValueError, TypeError):
        return manifest["config"]


def _check_resumable(out_dir: str, manifest: Dict[str, Any], config: DatasetConfig) -> None:
    """Refuse (DatasetError) a folder whose samples ``config`` would not continue: another
    config, or fewer maps. More maps grow it, when its last shard is whole (``n_maps`` was a
    multiple of ``maps_per_shard``): every shard it holds is then the same shard in the
    larger dataset."""
    stored = _stored_key(manifest, config)
    key = config.sample_key()
    if not isinstance(stored, dict) or dict(stored, n_maps=key["n_maps"]) != key:
        raise DatasetError("%s holds a dataset of another config; use a new folder (its config:"
                           " %s)" % (out_dir, json.dumps(manifest["config"], sort_keys=True)))
    had = int(stored["n_maps"])
    if config.n_maps < had:
        raise DatasetError("%s holds %d maps' dataset; --maps %d would not continue it (more "
                           "maps grow it; fewer: use a new folder)" % (out_dir, had,
                                                                      config.n_maps))
    if config.n_maps > had and had % config.maps_per_shard:
        raise DatasetError("%s: its last shard is partial (%d maps, %d a shard), so it cannot "
                           "grow to %d maps; use a new folder" % (out_dir, had,
                                                                config.maps_per_shard,
                                                                config.n_maps))


def _totals(shards: List[Dict[str, Any]]) -> Dict[str, Any]:
    keys = ("samples", "train", "validation", "maps", "tasks", "planned", "valid", "margin",
            "timed_out", "budget_hits", "generation_failed")
    return {k: int(sum(s.get(k, 0) for s in shards)) for k in keys}


def build_dataset(out_dir: str, config: DatasetConfig, workers: Optional[int] = None,
                  progress: bool = True, ray_address: Optional[str] = None) -> Dict[str, Any]:
    """Generate (or finish) the dataset of ``config`` in ``out_dir``; returns the manifest.

    Maps are planned in parallel (engine ``config.engine``: ``workers`` processes or Ray CPUs,
    default all of this machine's, or of the Ray cluster at ``ray_address``); the parent
    writes each shard once all its map seeds are in.

    Raises:
        DatasetError: ``out_dir`` holds a dataset of another config, or the engine is missing.
    """
    os.makedirs(out_dir, exist_ok=True)
    manifest = read_manifest(out_dir)
    if manifest is None:
        manifest = _new_manifest(config)
    else:
        _check_resumable(out_dir, manifest, config)
        manifest["config"]["n_maps"] = config.n_maps
    done = {s["index"] for s in manifest["shards"]
            if os.path.isfile(os.path.join(out_dir, s["file"]))}
    manifest["shards"] = [s for s in manifest["shards"] if s["index"] in done]
    pending = [k for k in range(config.n_shards) if k not in done]
    seed_shard = {seed: k for k in pending for seed in config.shard_seeds(k)}
    buffers: Dict[int, Dict[int, Tuple[Dict[str, np.ndarray], Dict[str, Any]]]] = \
        {k: {} for k in pending}
    cfg_json = config.model_dump_json()
    jobs = [(seed, cfg_json) for seed in sorted(seed_shard)]

    from tqdm import tqdm

    t0 = time.perf_counter()
    n_samples = 0
    worker_s = 0.0
    if config.engine == "ray" and jobs:
        pool = make_pool("ray", workers, ray_address)
    else:
        local = max(1, int(workers or os.cpu_count() or 1))
        pool = make_pool("local", min(local, max(1, len(jobs))))
        pool.workers = local      # the per-core figure counts the cores asked for
    start_s = time.perf_counter() - t0
    with pool, tqdm(total=len(jobs), desc="dataset", unit="map", disable=not progress) as bar:
        for seed, samples, stats in pool.imap_unordered(_map_job, jobs, chunksize=1):
            k = seed_shard[seed]
            buffers[k][seed] = (samples, stats)
            n_samples += len(samples["map_seed"])
            worker_s += stats["worker_s"]
            bar.update(1)
            bar.set_postfix(samples=n_samples)
            if len(buffers[k]) == len(config.shard_seeds(k)):
                manifest["shards"].append(_write_shard(out_dir, config, k, buffers.pop(k)))
                manifest["shards"].sort(key=lambda s: s["index"])
                manifest["totals"] = _totals(manifest["shards"])
                _atomic_json(os.path.join(out_dir, MANIFEST_NAME), manifest)
    wall = time.perf_counter() - t0
    workers = pool.workers
    manifest["runs"].append({
        "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "engine": config.engine, "workers": workers, "cpu_count": os.cpu_count(),
        "ray_address": ray_address if config.engine == "ray" else None,
        "engine_start_s": round(start_s, 3),
        "maps": len(jobs), "shards_written": len(pending), "samples": n_samples,
        "wall_s": round(wall, 3), "worker_s": round(worker_s, 3),
        "samples_per_core_s": (n_samples / (wall * workers)) if jobs and wall > 0 else None,
        "samples_per_worker_s": (n_samples / worker_s) if worker_s > 0 else None,
    })
    manifest["totals"] = _totals(manifest["shards"])
    _atomic_json(os.path.join(out_dir, MANIFEST_NAME), manifest)
    return manifest


def _write_shard(out_dir: str, cfg: DatasetConfig, k: int,
                 per_seed: Dict[int, Tuple[Dict[str, np.ndarray], Dict[str, Any]]]
                 ) -> Dict[str, Any]:
    """Write shard k (its maps' samples in seed order) and return its manifest entry."""
    seeds = sorted(per_seed)
    parts = [per_seed[s][0] for s in seeds]
    arrays = {key: np.concatenate([p[key] for p in parts]) for key in parts[0]}
    name = cfg.shard_name(k)
    if cfg.format == "compact":
        _atomic_savez(os.path.join(out_dir, name), _compact(cfg, arrays, [
            (s, per_seed[s][1]) for s in seeds if not per_seed[s][1]["generation_failed"]]))
    else:
        _atomic_savez(os.path.join(out_dir, name), arrays)
    stats = [per_seed[s][1] for s in seeds]
    n_val = int(sum(len(per_seed[s][0]["map_seed"]) for s in seeds
                    if cfg.split_of(s) == "validation"))
    n = len(arrays["map_seed"])
    return {
        "index": k, "file": name, "seeds": [seeds[0], seeds[-1]], "maps": len(seeds),
        "samples": n, "train": n - n_val, "validation": n_val,
        "tasks": int(sum(s["tasks"] for s in stats)),
        "planned": int(sum(s["planned"] for s in stats)),
        "valid": int(sum(s["valid"] for s in stats)),
        "margin": int(sum(s["margin"] for s in stats)),
        "timed_out": int(sum(s["timed_out"] for s in stats)),
        "budget_hits": int(sum(s["budget_hits"] for s in stats)),
        "generation_failed": int(sum(s["generation_failed"] for s in stats)),
        "plan_s": round(float(sum(s["plan_s"] for s in stats)), 3),
    }


def _compact(cfg: DatasetConfig, arrays: Dict[str, np.ndarray],
             maps: List[Tuple[int, Dict[str, Any]]]) -> Dict[str, np.ndarray]:
    """The compact shard of full ``arrays`` (module docstring); ``maps``: (seed, figures)."""
    if cfg.tasks_per_map > np.iinfo(np.int16).max:
        raise DatasetError("format compact stores task indices as int16: tasks_per_map must "
                           "be at most %d" % np.iinfo(np.int16).max)
    return {
        "trajectory": arrays["trajectory"].astype(np.float16),
        "duration": arrays["duration"].astype(np.float32),
        "map_seed": arrays["map_seed"].astype(np.int32),
        "task_index": arrays["task_index"].astype(np.int16),
        "map_seeds": np.array([s for s, _ in maps], dtype=np.int64),
        "map_families": np.array([cfg.family_of(s) for s, _ in maps], dtype="<U16"),
        "map_params": np.array([st["params"] for _, st in maps], dtype=str).reshape(-1),
        "map_hashes": np.array([st["map_hash"] for _, st in maps], dtype="<U16"),
    }


def _expand(cfg: DatasetConfig, path: str, data: Dict[str, np.ndarray], keep: np.ndarray
            ) -> Dict[str, np.ndarray]:
    """The full arrays of a compact shard's samples where ``keep`` [N] is True: each map
    regenerated (its hash checked), every key recomputed as ``map_samples`` does."""
    from cqtd.calibration import DEFAULT_CALIBRATION_DIR, TeamGeometry

    geom = TeamGeometry.load(cfg.calibration_dir or DEFAULT_CALIBRATION_DIR)
    hashes = dict(zip((int(s) for s in data["map_seeds"]), (str(h) for h in data["map_hashes"])))
    seeds = data["map_seed"].astype(np.int64)
    rows: List[Dict[str, Any]] = []
    for seed in sorted(set(int(s) for s in seeds[keep])):
        emap, tasks, _ = generate_map(seed, cfg, geom)
        if map_hash(emap) != hashes.get(seed):
            raise DatasetError("%s: map seed %d does not regenerate bit-exactly (hash %s, "
                               "stored %s): another generator revision or calibration made "
                               "this shard" % (path, seed, map_hash(emap), hashes.get(seed)))
        for i in np.nonzero(keep & (seeds == seed))[0]:
            task = tasks[int(data["task_index"][i])]
            rows.append(_sample_row(emap, geom, cfg, seed, task,
                                    data["trajectory"][i].astype(np.float32),
                                    float(data["duration"][i])))
    return _stack_rows(cfg, rows)


# ---------------------------------------------------------------------------- the reader
def load_shards(out_dir: str, split: str = "train",
                workers: Optional[int] = None) -> Dict[str, np.ndarray]:
    """The samples of ``split`` ("train", "validation" or "all") of the folder's completed
    shards, stacked (keys as in the module docstring), in shard then seed order. A compact
    dataset's maps are regenerated (~0.13 s a map on one core here: 45 min for the 21,000 maps
    of the families dataset) and its samples expanded to the same keys, the shards spread over
    ``workers`` spawned processes (None: one per core; 1: this process). The arrays do not
    depend on the worker count."""
    if split not in ("train", "validation", "all"):
        raise ValueError("split must be 'train', 'validation' or 'all', got %r" % split)
    manifest = read_manifest(out_dir)
    if manifest is None:
        raise DatasetError("%s: no %s (not a dataset folder)" % (out_dir, MANIFEST_NAME))
    cfg_json = json.dumps(manifest["config"])
    cfg = DatasetConfig.model_validate_json(cfg_json)
    paths = [os.path.join(out_dir, entry["file"]) for entry in manifest["shards"]]
    for path in paths:
        if not os.path.isfile(path):
            raise DatasetError("%s: shard listed in the manifest is missing" % path)
    jobs = [(path, cfg_json, split) for path in paths]
    n = min(len(jobs), max(1, int(workers or os.cpu_count() or 1)))
    if cfg.format != "compact":
        n = 1                       # nothing to compute: reading is all
    with _ProcessPool(n) as pool:
        parts = list(pool.imap(_read_shard, jobs))
    if not parts:
        return _empty_samples(cfg)
    return concat_consuming(parts)


def concat_consuming(parts: List[Dict[str, np.ndarray]]) -> Dict[str, np.ndarray]:
    """The arrays of ``parts`` (dicts with the same keys) concatenated key by key, as
    ``np.concatenate`` would, each part's array dropped from its dict once copied. The output
    is allocated empty (its pages are only taken as they are written), so the peak stays near
    the parts' own size plus one part's array instead of twice the lot: a training set's
    height windows are gigabytes."""
    out = {}
    for k in list(parts[0]):
        first = parts[0][k]
        n = sum(len(p[k]) for p in parts)
        dst = np.empty((n,) + first.shape[1:], dtype=np.result_type(*(p[k] for p in parts)))
        a = 0
        for p in parts:
            src = p.pop(k)
            if src.shape[1:] != first.shape[1:]:
                raise ValueError("%s: parts of shape %s and %s" % (k, first.shape[1:],
                                                                   src.shape[1:]))
            dst[a:a + len(src)] = src
            a += len(src)
            del src
        out[k] = dst
    return out


def _read_shard(job: Tuple[str, str, str]) -> Dict[str, np.ndarray]:
    """Pool entry point: (shard path, config JSON, split) -> that shard's samples of the split."""
    path, cfg_json, split = job
    cfg = DatasetConfig.model_validate_json(cfg_json)
    with np.load(path, allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files}
    keep = np.array([split == "all" or cfg.split_of(int(s)) == split
                     for s in arrays["map_seed"]], dtype=bool).reshape(-1)
    if cfg.format == "compact":
        return _expand(cfg, path, arrays, keep)
    return {k: v[keep] for k, v in arrays.items()}


def describe_throughput(manifest: Dict[str, Any]) -> str:
    """One line on the last run's throughput."""
    run = manifest["runs"][-1] if manifest.get("runs") else None
    tot = manifest.get("totals", {})
    if run is None:
        return "no run recorded"
    spc = run["samples_per_core_s"]
    return ("%d samples from %d maps this run in %.1f s on %d worker(s): %s samples per "
            "core-second; dataset: %d samples (%d train, %d validation) of %d tasks"
            % (run["samples"], run["maps"], run["wall_s"], run["workers"],
               "n/a" if spc is None or not math.isfinite(spc) else "%.3f" % spc,
               tot.get("samples", 0), tot.get("train", 0), tot.get("validation", 0),
               tot.get("tasks", 0)))
