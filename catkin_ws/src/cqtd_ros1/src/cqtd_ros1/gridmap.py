"""grid_map_msgs/GridMap decoding, whether or not grid_map_msgs is installed.

Subscribe with ``rospy.AnyMsg``; ``GridMapDecoder.decode`` takes the message class from the
connection header's own md5sum and message definition (built with ``genpy.dynamic``, as
``rostopic echo`` does, and remembered per (md5sum, definition), so one publisher's wrong
definition never decides how another's messages are read), deserialises the raw bytes on
genpy's numpy path (a layer becomes one ``numpy.frombuffer`` array, not a Python float per
cell: a 2000 x 2000 map decodes in tens of milliseconds) and returns the chosen layer as a core
``ElevationMap`` (grid_map's column-major, circular-buffer layout handled by
``ElevationMap.from_grid_map``; heights checked against ``MAX_ABS_HEIGHT_M``). Anything wrong
with a message is a ``MapError`` saying what.
"""

import collections
import functools
import math
from typing import Any, Dict, Optional, Tuple, Union

import numpy as np

from cqtd.terrain.elevation_map import ElevationMap, MapError

GRID_MAP_TYPE = "grid_map_msgs/GridMap"

#: grid_map_msgs/GridMap's full definition (for tests and tools that publish one without
#: grid_map_msgs installed); field names and types as in ANYbotics/grid_map.
GRID_MAP_DEFINITION = """GridMapInfo info
string[] layers
string[] basic_layers
std_msgs/Float32MultiArray[] data
uint16 outer_start_index
uint16 inner_start_index

================================================================================
MSG: grid_map_msgs/GridMapInfo
Header header
float64 resolution
float64 length_x
float64 length_y
geometry_msgs/Pose pose

================================================================================
MSG: std_msgs/Header
uint32 seq
time stamp
string frame_id

================================================================================
MSG: geometry_msgs/Pose
Point position
Quaternion orientation

================================================================================
MSG: geometry_msgs/Point
float64 x
float64 y
float64 z

================================================================================
MSG: geometry_msgs/Quaternion
float64 x
float64 y
float64 z
float64 w

================================================================================
MSG: std_msgs/Float32MultiArray
MultiArrayLayout  layout
float32[]         data

================================================================================
MSG: std_msgs/MultiArrayLayout
MultiArrayDimension[] dim
uint32 data_offset

================================================================================
MSG: std_msgs/MultiArrayDimension
string label
uint32 size
uint32 stride
"""


def _installed_class() -> Optional[Any]:
    try:
        from grid_map_msgs.msg import GridMap  # type: ignore
    except ImportError:
        return None
    return GridMap


def _generated_class(definition: str) -> Any:
    """The class genpy builds from a full (``gendeps --cat``) GridMap definition; MapError if
    it does not build."""
    import genpy.dynamic

    try:
        return genpy.dynamic.generate_dynamic(GRID_MAP_TYPE, definition)[GRID_MAP_TYPE]
    except Exception as err:  # genmsg raises several kinds on a malformed definition
        raise MapError("the publisher's %s definition does not build a message class (%s: %s)"
                       % (GRID_MAP_TYPE, type(err).__name__, err)) from err


@functools.lru_cache(maxsize=1)
def _default_class() -> Any:
    """The class built from ``GRID_MAP_DEFINITION``, built once."""
    return _generated_class(GRID_MAP_DEFINITION)


def grid_map_class(definition: str = GRID_MAP_DEFINITION) -> Any:
    """The GridMap message class: grid_map_msgs' own if installed, else built from
    ``definition``."""
    cls = _installed_class()
    if cls is not None:
        return cls
    if definition == GRID_MAP_DEFINITION:
        return _default_class()
    return _generated_class(definition)


class GridMapDecoder:
    """Turns raw GridMap messages (rospy.AnyMsg) into ElevationMaps of one layer.

    Args:
        layer: the layer to read (``elevation`` by default).
        cache_size: how many distinct (md5sum, message definition) pairs are remembered,
            classes and rejected definitions alike (the oldest is forgotten first).
    """

    def __init__(self, layer: str = "elevation", cache_size: int = 8):
        self.layer = layer
        self.cache_size = max(1, int(cache_size))
        self._classes: "collections.OrderedDict[Tuple[str, str], Union[Any, MapError]]" = \
            collections.OrderedDict()

    def message_class(self, header: Dict[str, str]) -> Any:
        """The class that reads messages of a connection with this header (its ``md5sum`` and
        ``message_definition``); MapError for a definition that does not build or whose md5sum
        is not the header's."""
        md5 = str(header.get("md5sum") or "*")
        definition = str(header.get("message_definition") or "")
        key = (md5, definition)
        found = self._classes.get(key)
        if found is None:
            found = self._build(md5, definition)
            self._classes[key] = found
            while len(self._classes) > self.cache_size:
                self._classes.popitem(last=False)
        else:
            self._classes.move_to_end(key)
        if isinstance(found, MapError):
            raise MapError(str(found))
        return found

    @staticmethod
    def _build(md5: str, definition: str) -> Union[Any, MapError]:
        installed = _installed_class()
        try:
            if installed is not None and (md5 == installed._md5sum or not definition):
                cls = installed
            elif definition:
                cls = _generated_class(definition)
            else:
                cls = grid_map_class()
        except MapError as err:
            return err
        if md5 != "*" and cls._md5sum != md5:
            return MapError("the connection's md5sum %s is not that of its %s definition (%s)%s"
                            % (md5, GRID_MAP_TYPE, cls._md5sum,
                               "" if definition else ": the header has no message_definition"))
        return cls

    def decode(self, raw: Any) -> ElevationMap:
        """``raw``: a rospy.AnyMsg (or an already typed GridMap). MapError on anything wrong."""
        msg = raw
        if hasattr(raw, "_buff"):
            header = getattr(raw, "_connection_header", None) or {}
            mtype = header.get("type", GRID_MAP_TYPE)
            if mtype != GRID_MAP_TYPE:
                raise MapError("map topic carries %s, expected %s" % (mtype, GRID_MAP_TYPE))
            msg = self.message_class(header)()
            try:
                msg.deserialize_numpy(raw._buff, np)   # arrays as numpy.frombuffer views
            except Exception as err:  # genpy raises several kinds on truncated data
                raise MapError("cannot deserialise the grid map (%s: %s)"
                               % (type(err).__name__, err)) from err
        try:
            return self.to_elevation_map(msg)
        except (AttributeError, TypeError) as err:  # a definition without GridMap's fields
            raise MapError("the message is not a usable %s (%s: %s)"
                           % (GRID_MAP_TYPE, type(err).__name__, err)) from err

    def to_elevation_map(self, msg: Any) -> ElevationMap:
        layers = list(msg.layers)
        if self.layer not in layers:
            raise MapError("grid map has no layer %r (layers: %s)"
                           % (self.layer, ", ".join(layers) or "none"))
        if len(msg.data) != len(layers):
            raise MapError("grid map names %d layers but carries %d data arrays"
                           % (len(layers), len(msg.data)))
        arr = msg.data[layers.index(self.layer)]
        dims = arr.layout.dim
        if len(dims) != 2:
            raise MapError("layer %r has %d dimensions, expected 2" % (self.layer, len(dims)))
        labels = [d.label for d in dims]
        if labels == ["column_index", "row_index"]:
            row_major, cols, rows = False, dims[0].size, dims[1].size
        elif labels == ["row_index", "column_index"]:
            row_major, rows, cols = True, dims[0].size, dims[1].size
        else:
            raise MapError("layer %r has layout labels %s" % (self.layer, labels))
        if len(arr.data) != rows * cols:
            raise MapError("layer %r has %d values, expected rows x cols = %d x %d = %d"
                           % (self.layer, len(arr.data), rows, cols, rows * cols))
        info = msg.info
        res = float(info.resolution)
        if not (math.isfinite(res) and res > 0):
            raise MapError("grid map resolution %r is not a positive number" % res)
        lx, ly = float(info.length_x), float(info.length_y)
        if not (abs(rows * res - lx) <= 0.5 * res and abs(cols * res - ly) <= 0.5 * res):
            raise MapError("grid map size %d x %d cells at %g m disagrees with its length "
                           "%.2f x %.2f m" % (rows, cols, res, lx, ly))
        p = info.pose.position
        try:
            return ElevationMap.from_grid_map(arr.data, (rows, cols), res, (p.x, p.y),
                                              (msg.outer_start_index, msg.inner_start_index),
                                              row_major)
        except MapError as err:
            raise MapError("layer %r: %s" % (self.layer, err)) from err


def elevation_map_to_grid_map(emap: ElevationMap, layer: str = "elevation", frame: str = "map"):
    """A GridMap message of one layer (for tests, bag writers and map publishers), of the
    ``rospy.numpy_msg`` kind of ``grid_map_class()``: its layer is one float32 array and
    serialises as one block of bytes (publish it on a ``grid_map_class()`` publisher)."""
    from rospy.numpy_msg import numpy_msg
    from std_msgs.msg import Float32MultiArray, MultiArrayDimension

    msg = numpy_msg(grid_map_class())()
    data, (rows, cols), center = emap.to_grid_map()
    msg.info.header.frame_id = frame
    msg.info.resolution = emap.resolution
    msg.info.length_x = rows * emap.resolution
    msg.info.length_y = cols * emap.resolution
    msg.info.pose.position.x, msg.info.pose.position.y = center
    msg.info.pose.orientation.w = 1.0
    msg.layers = [layer]
    arr = Float32MultiArray()   # genpy serialises nested messages by their fields
    arr.layout.dim = [MultiArrayDimension("column_index", cols, rows * cols),
                      MultiArrayDimension("row_index", rows, rows)]
    arr.data = np.ascontiguousarray(data, dtype="<f4")
    msg.data = [arr]
    return msg
