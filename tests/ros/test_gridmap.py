"""cqtd_ros1.gridmap: GridMap bytes as rospy.AnyMsg carries them (``_buff`` and the connection
header) decoded into ElevationMaps; publishers with a wrong definition, malformed layers and
garbage heights are MapErrors that poison nothing. No master is needed."""

import io
import math
import time

import genpy.dynamic
import numpy as np
import pytest
import rospy

from cqtd.terrain.elevation_map import ElevationMap, MapError
from cqtd_ros1.gridmap import (GRID_MAP_DEFINITION, GRID_MAP_TYPE, GridMapDecoder,
                               elevation_map_to_grid_map, grid_map_class)

# genpy's numpy serialiser (what a numpy_msg publisher runs) calls ndarray.tostring().
pytestmark = pytest.mark.filterwarnings(
    "ignore:tostring\\(\\) is deprecated:DeprecationWarning")

#: a publisher that calls its message grid_map_msgs/GridMap but defines it otherwise
WRONG_DEFINITION = "string[] layers\nfloat32[] data\n"
#: a definition genmsg cannot build (a field of a type it is not given)
BROKEN_DEFINITION = "GridMapInfo info\nstring[] layers\nnot/AType[] data\n"


def sample_map(shape=(30, 40), resolution=0.1, origin=(1.05, -2.05)):
    rng = np.random.default_rng(3)
    elev = rng.normal(0.0, 0.3, shape).astype(np.float32)
    elev[shape[0] // 2, shape[1] // 3] = np.nan
    return ElevationMap(elev, resolution, origin)


def any_msg(msg, md5=None, definition=None, mtype=GRID_MAP_TYPE):
    """``msg`` as a subscriber with rospy.AnyMsg gets it: raw bytes and the publisher's
    connection header (its md5sum and definition unless overridden)."""
    buff = io.BytesIO()
    msg.serialize(buff)
    raw = rospy.AnyMsg()
    raw._buff = buff.getvalue()
    raw._connection_header = {"type": mtype, "callerid": "/publisher",
                              "md5sum": msg._md5sum if md5 is None else md5,
                              "message_definition": (msg._full_text if definition is None
                                                     else definition)}
    return raw


def good(emap=None, **changes):
    return any_msg(elevation_map_to_grid_map(emap or sample_map()), **changes)


def assert_same_map(a, b):
    np.testing.assert_array_equal(a.elevation, b.elevation)   # NaN where NaN
    assert a.resolution == pytest.approx(b.resolution)
    np.testing.assert_allclose(a.origin, b.origin, atol=1e-9)


def wrong_publisher_msg():
    cls = genpy.dynamic.generate_dynamic(GRID_MAP_TYPE, WRONG_DEFINITION)[GRID_MAP_TYPE]
    return any_msg(cls(layers=["elevation"], data=[0.0] * 12))


# ------------------------------------------------------------------ decoding
def test_round_trip_through_bytes():
    emap = sample_map()
    assert_same_map(GridMapDecoder().decode(good(emap)), emap)


def test_a_typed_message_decodes_too():
    emap = sample_map()
    assert_same_map(GridMapDecoder().decode(elevation_map_to_grid_map(emap)), emap)


def test_a_wrapped_circular_buffer_through_bytes():
    emap = sample_map((6, 5))
    msg = elevation_map_to_grid_map(emap)
    rows, cols = 5, 6
    matrix = np.asarray(msg.data[0].data).reshape(cols, rows).T        # [i, j]
    stored = np.roll(matrix, shift=(2, 1), axis=(0, 1))                # B[(i+2)%r, (j+1)%c]
    msg.data[0].data = np.ascontiguousarray(stored.T).reshape(-1)
    msg.outer_start_index, msg.inner_start_index = 2, 1
    assert_same_map(GridMapDecoder().decode(any_msg(msg)), emap)


def test_a_header_without_definition_uses_the_known_one():
    emap = sample_map()
    assert_same_map(GridMapDecoder().decode(good(emap, definition="")), emap)
    with pytest.raises(MapError, match="md5sum 0123.*no message_definition"):
        GridMapDecoder().decode(good(emap, definition="", md5="0123"))


def test_a_large_map_decodes_on_the_numpy_path():
    emap = sample_map((2000, 2000), 0.05, (0.025, 0.025))
    t0 = time.perf_counter()
    msg = elevation_map_to_grid_map(emap)
    raw = any_msg(msg)
    t1 = time.perf_counter()
    decoder = GridMapDecoder()
    back = decoder.decode(raw)
    t2 = time.perf_counter()
    decoder.decode(raw)
    t3 = time.perf_counter()
    print("2000 x 2000 GridMap: build + serialise %.3f s, first decode %.3f s, decode %.3f s"
          % (t1 - t0, t2 - t1, t3 - t2))
    assert isinstance(msg.data[0].data, np.ndarray), "the layer is one array, not floats"
    assert len(raw._buff) > 4 * 2000 * 2000
    assert_same_map(back, emap)


# ------------------------------------------------------------------ publishers' definitions
@pytest.mark.parametrize("bad, words", [
    (wrong_publisher_msg, "names 1 layers but carries 12 data arrays"),
    (lambda: good(definition=BROKEN_DEFINITION), "definition does not build"),
    (lambda: good(md5="0123456789abcdef0123456789abcdef"), "md5sum 0123"),
    (lambda: good(mtype="std_msgs/String"), "carries std_msgs/String"),
])
def test_a_wrong_publisher_first_never_poisons_the_good_ones(bad, words):
    decoder = GridMapDecoder()
    with pytest.raises(MapError, match=words):
        decoder.decode(bad())
    emap = sample_map()
    assert_same_map(decoder.decode(good(emap)), emap)
    with pytest.raises(MapError, match=words):   # and the good one does not cure the bad one
        decoder.decode(bad())
    assert_same_map(decoder.decode(good(emap)), emap)


def test_the_class_cache_is_bounded():
    decoder = GridMapDecoder(cache_size=2)
    emap = sample_map()
    raws = [good(emap, definition=GRID_MAP_DEFINITION + "\n" * k) for k in range(1, 4)]
    first = decoder.message_class(raws[0]._connection_header)
    for raw in raws:
        assert_same_map(decoder.decode(raw), emap)
    assert len(decoder._classes) == 2
    assert decoder.message_class(raws[0]._connection_header) is not first, "forgotten"
    assert decoder.message_class(raws[2]._connection_header) is \
        decoder.message_class(raws[2]._connection_header)


# ------------------------------------------------------------------ malformed maps
def msg_with(**changes):
    msg = elevation_map_to_grid_map(sample_map((6, 5)))
    for key, value in changes.items():
        target = msg
        *path, last = key.split("__")
        for name in path:
            target = getattr(target, name)
        setattr(target, last, value)
    return msg


@pytest.mark.parametrize("changes, words", [
    ({"layers": ["height"]}, "no layer 'elevation' \\(layers: height\\)"),
    ({"layers": []}, "no layer 'elevation' \\(layers: none\\)"),
    ({"data": []}, "names 1 layers but carries 0 data arrays"),
    ({"layers": ["elevation", "variance"]}, "names 2 layers but carries 1 data arrays"),
    ({"info__resolution": 0.0}, "resolution 0.0 is not a positive number"),
    ({"info__resolution": float("nan")}, "resolution nan"),
    ({"info__length_x": float("nan")}, "disagrees with its length"),
    ({"info__length_y": 99.0}, "disagrees with its length"),
    ({"info__pose__position__x": float("inf")}, "origin must be two finite numbers"),
])
def test_malformed_grid_maps_are_map_errors(changes, words):
    with pytest.raises(MapError, match=words):
        GridMapDecoder().decode(any_msg(msg_with(**changes)))


@pytest.mark.parametrize("values, words", [
    ([], "layer 'elevation' has 0 values, expected rows x cols = 5 x 6 = 30"),
    ([0.0] * 29, "has 29 values"),
    ([0.0] * 31, "has 31 values"),
])
def test_empty_or_short_layers_are_map_errors(values, words):
    msg = msg_with()
    msg.data[0].data = np.array(values, dtype=np.float32)
    with pytest.raises(MapError, match=words):
        GridMapDecoder().decode(any_msg(msg))


def test_layout_errors():
    msg = msg_with()
    msg.data[0].layout.dim = msg.data[0].layout.dim[:1]
    with pytest.raises(MapError, match="1 dimensions, expected 2"):
        GridMapDecoder().decode(any_msg(msg))
    msg.data[0].layout.dim = list(reversed(msg_with().data[0].layout.dim))
    msg.data[0].layout.dim[0].label = "x"
    with pytest.raises(MapError, match="layout labels"):
        GridMapDecoder().decode(any_msg(msg))
    msg = msg_with()
    for dim in msg.data[0].layout.dim:
        dim.size = 1
    msg.data[0].data = np.zeros(1, np.float32)
    msg.info.length_x = msg.info.length_y = msg.info.resolution
    with pytest.raises(MapError, match="at least 2 x 2"):
        GridMapDecoder().decode(any_msg(msg))


@pytest.mark.parametrize("value", [1e30, -1e30, np.inf, np.nan])
def test_garbage_heights(value):
    """Every cell 1e30 (as measured: that map crashed the planner); NaN is merely unknown."""
    msg = msg_with()
    msg.data[0].data = np.full(30, value, np.float32)
    raw = any_msg(msg)
    if math.isnan(value):
        assert np.isnan(GridMapDecoder().decode(raw).elevation).all()
        return
    with pytest.raises(MapError) as err:
        GridMapDecoder().decode(raw)
    assert "30 of 30 cells outside the physical range" in str(err.value)
    assert ("e.g. %g" % value) in str(err.value)


def test_truncated_bytes_and_garbage_bytes():
    raw = good()
    decoder = GridMapDecoder()
    for cut in (0, 10, 200, len(raw._buff) // 2, len(raw._buff) - 1):
        short = rospy.AnyMsg()
        short._buff = raw._buff[:cut]
        short._connection_header = raw._connection_header
        with pytest.raises(MapError):
            decoder.decode(short)
    rng = np.random.default_rng(0)
    for _ in range(20):
        junk = rospy.AnyMsg()
        junk._buff = rng.integers(0, 256, 300, dtype=np.uint8).tobytes()
        junk._connection_header = raw._connection_header
        with pytest.raises(MapError):
            decoder.decode(junk)


def test_grid_map_class_is_built_once():
    assert grid_map_class() is grid_map_class()
