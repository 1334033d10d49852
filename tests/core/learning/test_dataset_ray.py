"""``cqtd dataset --engine ray``: a real local Ray instance plans the same shards as the local
engine, finishes a dataset another engine started, and reruns a map whose worker died."""
import os
import shutil

import numpy as np
import pytest

from cqtd.learning.dataset import DatasetConfig, build_dataset, make_pool

from test_dataset import TINY, _shards

ray = pytest.importorskip("ray")


@pytest.fixture(scope="module")
def ray_instance():
    """One local Ray instance (2 CPUs) for the module; the pools join it."""
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()


@pytest.fixture(scope="module")
def local_tiny(tmp_path_factory):
    d = str(tmp_path_factory.mktemp("local"))
    build_dataset(d, DatasetConfig(**TINY), workers=1, progress=False)
    return d


def _same_shards(a, b):
    ma, sa = _shards(a)
    mb, sb = _shards(b)
    assert sorted(sa) == sorted(sb) and len(sa) == 2
    for name in sa:
        assert sorted(sa[name]) == sorted(sb[name])
        for key in sa[name]:
            assert np.array_equal(sa[name][key], sb[name][key]), (name, key)
    assert ma["totals"] == mb["totals"]
    return ma, mb


def test_ray_engine_writes_the_local_engines_shards(ray_instance, local_tiny, tmp_path):
    d = str(tmp_path / "ray")
    m = build_dataset(d, DatasetConfig(**dict(TINY, engine="ray")), workers=2, progress=False)
    _same_shards(local_tiny, d)
    run = m["runs"][-1]
    assert run["engine"] == "ray" and run["workers"] == 2 and run["samples"] > 0
    assert m["config"] == DatasetConfig(**TINY).sample_key()     # the engine is no sample key


def test_ray_engine_finishes_a_dataset_the_local_engine_started(ray_instance, local_tiny,
                                                               tmp_path):
    d = str(tmp_path / "resumed")
    shutil.copytree(local_tiny, d)
    kept = os.path.join(d, DatasetConfig(**TINY).shard_name(0))
    lost = os.path.join(d, DatasetConfig(**TINY).shard_name(1))
    os.remove(lost)
    before = os.stat(kept).st_mtime_ns
    m = build_dataset(d, DatasetConfig(**dict(TINY, engine="ray")), workers=2, progress=False)
    assert m["runs"][-1]["shards_written"] == 1 and m["runs"][-1]["maps"] == 1
    assert os.stat(kept).st_mtime_ns == before
    _same_shards(local_tiny, d)


def test_a_map_whose_ray_worker_dies_is_planned_again(ray_instance, tmp_path):
    marks = str(tmp_path)

    def dies_once(job):           # defined here: Ray ships it by value to its workers
        mark = os.path.join(marks, "tried_%d" % job)
        if not os.path.exists(mark):
            open(mark, "w").close()
            os._exit(1)            # the worker process dies mid-task
        return job * 10

    with make_pool("ray", 2) as pool:
        got = sorted(pool.imap_unordered(dies_once, range(3)))
    assert got == [0, 10, 20]
    assert sorted(os.listdir(marks)) == ["tried_0", "tried_1", "tried_2"]
