"""grid_map_msgs/GridMap decoding, whether or not grid_map_msgs is installed.

Subscribe with ``rospy.AnyMsg``; ``GridMapDecoder.decode`` builds the message class from the
connection's own message definition (``genpy.dynamic``, as ``rostopic echo`` does) the first
time, deserialises the raw bytes and returns the chosen layer as a core ``ElevationMap``
(grid_map's column-major, circular-buffer layout handled by ``ElevationMap.from_grid_map``).
"""

import math
from typing import Any, Optional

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


def grid_map_class(definition: str = GRID_MAP_DEFINITION) -> Any:
    """The GridMap message class: grid_map_msgs' own if installed, else built from
    ``definition``."""
    try:
        from grid_map_msgs.msg import GridMap  # type: ignore
        return GridMap
    except ImportError:
        import genpy.dynamic
        return genpy.dynamic.generate_dynamic(GRID_MAP_TYPE, definition)[GRID_MAP_TYPE]


class GridMapDecoder:
    """Turns raw GridMap messages (rospy.AnyMsg) into ElevationMaps of one layer."""

    def __init__(self, layer: str = "elevation"):
        self.layer = layer
        self._cls: Optional[Any] = None

    def decode(self, raw: Any) -> ElevationMap:
        """``raw``: a rospy.AnyMsg (or an already typed GridMap). MapError on anything wrong."""
        msg = raw
        if hasattr(raw, "_buff"):
            header = getattr(raw, "_connection_header", None) or {}
            mtype = header.get("type", GRID_MAP_TYPE)
            if mtype != GRID_MAP_TYPE:
                raise MapError("map topic carries %s, expected %s" % (mtype, GRID_MAP_TYPE))
            if self._cls is None:
                self._cls = grid_map_class(header.get("message_definition") or GRID_MAP_DEFINITION)
            msg = self._cls()
            try:
                msg.deserialize(raw._buff)
            except Exception as err:  # genpy raises several kinds on truncated data
                raise MapError("cannot deserialise the grid map (%s)" % err) from err
        return self.to_elevation_map(msg)

    def to_elevation_map(self, msg: Any) -> ElevationMap:
        if self.layer not in msg.layers:
            raise MapError("grid map has no layer %r (layers: %s)"
                           % (self.layer, ", ".join(msg.layers) or "none"))
        arr = msg.data[msg.layers.index(self.layer)]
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
        info = msg.info
        res = info.resolution
        if not (math.isfinite(res) and res > 0):
            raise MapError("grid map resolution %r is not a positive number" % res)
        if abs(rows * res - info.length_x) > 0.5 * res or abs(cols * res - info.length_y) > 0.5 * res:
            raise MapError("grid map size %d x %d cells at %g m disagrees with its length "
                           "%.2f x %.2f m" % (rows, cols, res, info.length_x, info.length_y))
        p = info.pose.position
        return ElevationMap.from_grid_map(arr.data, (rows, cols), res, (p.x, p.y),
                                          (msg.outer_start_index, msg.inner_start_index),
                                          row_major)


def elevation_map_to_grid_map(emap: ElevationMap, layer: str = "elevation", frame: str = "map"):
    """A GridMap message of one layer (for tests, bag writers and map publishers)."""
    from std_msgs.msg import Float32MultiArray, MultiArrayDimension

    cls = grid_map_class()
    msg = cls()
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
    arr.data = [float(v) for v in data]
    msg.data = [arr]
    return msg
