"""cqtd.io.atomic: a file is replaced whole or not at all."""
import os

import numpy as np
import pytest

from cqtd.io.atomic import replacing, write_text_atomic


def test_text_replaces_the_file(tmp_path):
    path = str(tmp_path / "a.json")
    write_text_atomic(path, "old")
    write_text_atomic(path, "new")
    with open(path) as f:
        assert f.read() == "new"
    assert os.listdir(str(tmp_path)) == ["a.json"]


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path):
    path = str(tmp_path / "a.npz")
    np.savez(path, x=np.arange(3))
    with pytest.raises(RuntimeError):
        with replacing(path, ".npz") as tmp:
            np.savez(tmp, x=np.arange(5))
            raise RuntimeError("killed mid-write")
    with np.load(path) as z:
        np.testing.assert_array_equal(z["x"], np.arange(3))
    assert os.listdir(str(tmp_path)) == ["a.npz"]


def test_the_suffix_keeps_numpy_from_renaming_the_temporary(tmp_path):
    path = str(tmp_path / "shard.npz")
    with replacing(path, ".npz") as tmp:
        assert tmp.endswith(".npz")
        np.savez_compressed(tmp, y=np.ones(2))
    with np.load(path) as z:
        np.testing.assert_array_equal(z["y"], np.ones(2))
    assert os.listdir(str(tmp_path)) == ["shard.npz"]
