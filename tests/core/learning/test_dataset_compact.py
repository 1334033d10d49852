"""The compact dataset format (cqtd.learning.dataset, format "compact") and family datasets."""
import json
import os

import numpy as np
import pytest

from cqtd.learning.dataset import (MANIFEST_NAME, DatasetConfig, DatasetError, build_dataset,
                                   load_shards)

#: Tiny maps as in test_dataset (8 m, 2 tasks each, horizon 16), over families and plain maps.
TINY = dict(first_seed=20, n_maps=4, tasks_per_map=2, horizon=16, window_m=8.0, window_cells=16,
            maps_per_shard=2, time_budget_s=60.0,
            terrain={"size_m": 8.0, "resolution": 0.1, "start_goal_distance_m": [3.0, 5.0],
                     "gate_edge_clearance_m": 2.0, "edge_margin_m": 1.0,
                     "scenario_mix": [["open", 1.0], ["straddle", 1.0]]})


@pytest.fixture(scope="module")
def pair(tmp_path_factory):
    """The same config (families far_origin and rough, then plain maps) in both formats."""
    out = {}
    for fams in (("far_origin", "rough"), ()):
        for fmt in ("full", "compact"):
            d = str(tmp_path_factory.mktemp("ds_%s_%d" % (fmt, len(fams))))
            build_dataset(d, DatasetConfig(format=fmt, families=list(fams), **TINY), workers=1,
                          progress=False)
            out[(fmt, len(fams))] = d
    return out


@pytest.mark.parametrize("n_fams", [2, 0])
def test_compact_reads_back_as_the_full_format(pair, n_fams):
    for split in ("all", "train", "validation"):
        full = load_shards(pair[("full", n_fams)], split)
        compact = load_shards(pair[("compact", n_fams)], split)
        assert set(full) == set(compact)
        for k in full:
            assert full[k].shape == compact[k].shape and full[k].dtype == compact[k].dtype, k
            if k == "trajectory":
                np.testing.assert_array_equal(compact[k],
                                              full[k].astype(np.float16).astype(np.float32))
                err = np.abs(compact[k] - full[k])
                assert np.all(err <= 2.0 ** -11 * np.abs(full[k]) + 1e-7)
            else:
                np.testing.assert_array_equal(compact[k], full[k], err_msg=k)
    assert len(load_shards(pair[("full", n_fams)], "all")["map_seed"]) >= 4


def test_reading_a_compact_dataset_in_two_processes_gives_the_same_arrays(pair):
    d = pair[("compact", 2)]
    for split in ("train", "all"):
        one, two = load_shards(d, split, workers=1), load_shards(d, split, workers=2)
        assert set(one) == set(two)
        for k in one:
            np.testing.assert_array_equal(one[k], two[k], err_msg=k)
    assert len(one["map_seed"]) >= 4


def test_family_datasets_label_each_map_with_its_family(pair):
    data = load_shards(pair[("full", 2)], "all")
    for seed, label in zip(data["map_seed"], data["scenario"]):
        assert label == ("far_origin", "rough")[seed % 2]
    far = data["map_seed"] % 2 == 0
    assert np.all(np.hypot(data["start"][far, 0], data["start"][far, 1]) > 90.0)


def test_compact_shards_hold_no_height_maps_and_are_smaller(pair):
    def size(d):
        with open(os.path.join(d, MANIFEST_NAME)) as f:
            m = json.load(f)
        return sum(os.path.getsize(os.path.join(d, s["file"])) for s in m["shards"]), m
    full_b, _ = size(pair[("full", 2)])
    compact_b, m = size(pair[("compact", 2)])
    assert compact_b * 2 < full_b   # tiny 16 x 16 windows here; see docs/learning.md for 64 x 64
    with np.load(os.path.join(pair[("compact", 2)], m["shards"][0]["file"])) as z:
        assert "height_map" not in z.files and z["trajectory"].dtype == np.float16
        fams = [("far_origin", "rough")[s % 2] for s in z["map_seeds"]]
        assert list(z["map_families"]) == fams and fams
        params = [json.loads(str(p)) for p in z["map_params"]]
        assert all(("origin" in p) == (f == "far_origin") for p, f in zip(params, fams))


def test_a_map_that_regenerates_differently_is_refused(pair, tmp_path):
    import shutil

    d = str(tmp_path / "tampered")
    shutil.copytree(pair[("compact", 0)], d)
    with open(os.path.join(d, MANIFEST_NAME)) as f:
        m = json.load(f)
    path = os.path.join(d, m["shards"][0]["file"])
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["map_hashes"] = np.array(["0" * 16] * len(arrays["map_hashes"]))
    np.savez_compressed(path, **arrays)
    with pytest.raises(DatasetError, match="does not regenerate bit-exactly"):
        load_shards(d, "all")


def test_the_format_and_families_are_part_of_the_config(pair):
    with pytest.raises(DatasetError, match="another config"):
        build_dataset(pair[("full", 0)], DatasetConfig(format="compact", **TINY), workers=1,
                      progress=False)
    with pytest.raises(ValueError, match="unknown terrain families"):
        DatasetConfig(families=["swamp"], **TINY)


def test_cli_dataset_format_and_families(tmp_path, capsys):
    from cqtd.cli import main

    out = str(tmp_path / "c")
    assert main(["dataset", "--out", out, "--first-seed", "3", "--maps", "1",
                 "--tasks-per-map", "1", "--workers", "1", "--format", "compact",
                 "--families", "goal_yaw"]) == 0
    with open(os.path.join(out, MANIFEST_NAME)) as f:
        cfg = json.load(f)["config"]
    assert cfg["format"] == "compact" and cfg["families"] == ["goal_yaw"]
    assert main(["dataset", "--out", out, "--maps", "1", "--families", "swamp"]) == 2
    assert "unknown terrain famil" in capsys.readouterr().err
