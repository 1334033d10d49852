"""RViz markers of team plans and team states (robot and payload boxes as line strips)."""

import math
from typing import List

import numpy as np
from geometry_msgs.msg import Point
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

from cqtd.calibration import TeamGeometry

_ROBOT_COLORS = (ColorRGBA(0.12, 0.47, 0.71, 1.0), ColorRGBA(1.0, 0.50, 0.05, 1.0))
_PAYLOAD_COLOR = ColorRGBA(0.1, 0.1, 0.1, 0.8)


def _box(cx, cy, z, yaw, lo, hi, half_w) -> List[Point]:
    c, s = math.cos(yaw), math.sin(yaw)
    pts = []
    for lx, ly in ((lo, -half_w), (hi, -half_w), (hi, half_w), (lo, half_w), (lo, -half_w)):
        pts.append(Point(cx + c * lx - s * ly, cy + s * lx + c * ly, z))
    return pts


#: The most points a map cloud holds (a 2000 x 2000 map is shown every 5th cell).
MAX_CLOUD_POINTS = 200000


def map_cloud(emap, stamp, frame: str = "map"):
    """The map's known cells as a sensor_msgs/PointCloud2 (x, y, height), thinned to at most
    ``MAX_CLOUD_POINTS`` (every k-th cell in both directions), for RViz. Packed with numpy in
    one copy: a per-point Python loop would hold the GIL long enough to stall the planner
    node's clock (0.38 s on a 2000 x 2000 map)."""
    from sensor_msgs.msg import PointCloud2, PointField
    from std_msgs.msg import Header

    ny, nx = emap.shape
    k = max(1, int(math.ceil(math.sqrt(nx * ny / float(MAX_CLOUD_POINTS)))))
    e = emap.elevation[::k, ::k]
    iy, ix = np.nonzero(np.isfinite(e))
    x = emap.origin[0] + ix * k * emap.resolution
    y = emap.origin[1] + iy * k * emap.resolution
    pts = np.ascontiguousarray(np.stack([x, y, e[iy, ix]], axis=1), dtype="<f4")
    fields = [PointField(name=n, offset=4 * i, datatype=PointField.FLOAT32, count=1)
              for i, n in enumerate("xyz")]
    return PointCloud2(header=Header(stamp=stamp, frame_id=frame), height=1,
                       width=len(pts), fields=fields, is_bigendian=False, point_step=12,
                       row_step=12 * len(pts), data=pts.tobytes(), is_dense=True)


def team_markers(geom: TeamGeometry, robots_xy: np.ndarray, robot_yaw: np.ndarray,
                 ns: str, stamp, frame: str = "map", z: float = 0.0,
                 every: int = 1, clear: bool = True) -> MarkerArray:
    """Boxes of robots and payload for states ``robots_xy`` [L, 2, 2], ``robot_yaw`` [L, 2]
    (every ``every``-th state and the last), as one MarkerArray in namespace ``ns``. ``clear``
    first deletes the display's previous markers (for a new plan); without it the boxes
    overwrite their own ids (for the moving team)."""
    arr = MarkerArray()
    if clear:
        m = Marker()
        m.header.frame_id = frame
        m.header.stamp = stamp
        m.ns = ns
        m.action = Marker.DELETEALL
        arr.markers.append(m)
    idx = list(range(0, len(robots_xy), max(1, every)))
    if len(robots_xy) and idx[-1] != len(robots_xy) - 1:
        idx.append(len(robots_xy) - 1)
    t_over = geom.overhang / geom.mount_distance
    mid = 0
    for k in idx:
        xy, yaw = robots_xy[k], robot_yaw[k]
        for i in range(2):
            m = _strip(frame, stamp, ns, mid, _ROBOT_COLORS[i])
            m.points = _box(xy[i, 0], xy[i, 1], z, yaw[i], -0.5 * geom.footprint_length[i],
                            0.5 * geom.footprint_length[i], 0.5 * geom.footprint_width[i])
            arr.markers.append(m)
            mid += 1
        d = xy[1] - xy[0]
        span = float(np.hypot(d[0], d[1]))
        psi = math.atan2(d[1], d[0])
        m = _strip(frame, stamp, ns, mid, _PAYLOAD_COLOR)
        m.points = _box(xy[0, 0], xy[0, 1], z + float(np.mean(geom.mount_height)), psi,
                        -t_over * span, (1 + t_over) * span, 0.5 * geom.payload_width)
        arr.markers.append(m)
        mid += 1
    return arr


def _strip(frame, stamp, ns, mid, color) -> Marker:
    m = Marker()
    m.header.frame_id = frame
    m.header.stamp = stamp
    m.ns = ns
    m.id = mid
    m.type = Marker.LINE_STRIP
    m.action = Marker.ADD
    m.pose.orientation.w = 1.0
    m.scale.x = 0.02
    m.color = color
    return m
