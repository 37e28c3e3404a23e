"""Contract messages built and read in one place: the heightmap grid as nav_msgs/MapMetaData and
a pose as geometry_msgs/PoseStamped."""

from __future__ import annotations

from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import MapMetaData

from .geometry import yaw_to_quaternion
from .grid import HeightmapGrid, Workspace
from .names import WORLD_FRAME

# MapMetaData carries the grid's origin (x_min, y_min, z_min) but no top: a reader keeps its own z_max,
# raised to at least this far above z_min so the box stays valid.
MIN_HEIGHT_SPAN_M = 1e-3


def grid_to_metadata(grid: HeightmapGrid, load_time=None) -> MapMetaData:
    msg = MapMetaData()
    if load_time is not None:
        msg.map_load_time = load_time
    msg.resolution = float(grid.resolution)
    msg.width, msg.height = grid.width, grid.height
    msg.origin.position.x = float(grid.workspace.x_min)
    msg.origin.position.y = float(grid.workspace.y_min)
    msg.origin.position.z = float(grid.workspace.z_min)
    msg.origin.orientation.w = 1.0
    return msg


def grid_from_metadata(msg, z_max: float = Workspace.z_max) -> HeightmapGrid:
    """The grid a MapMetaData (or a bag's deserialised copy of one) describes; ValueError/TypeError when
    it describes none. `z_max`: the reader's own top of the box (see MIN_HEIGHT_SPAN_M)."""
    res = float(msg.resolution)
    origin = msg.origin.position
    x0, y0, z0 = float(origin.x), float(origin.y), float(origin.z)
    workspace = Workspace(x0, x0 + int(msg.width) * res, y0, y0 + int(msg.height) * res, z0,
                          max(float(z_max), z0 + MIN_HEIGHT_SPAN_M))
    return HeightmapGrid(workspace, res)


def pose_stamped(x: float, y: float, z: float, yaw: float | None = None, stamp=None, frame_id: str = WORLD_FRAME,
                 quaternion: tuple[float, float, float, float] | None = None) -> PoseStamped:
    """A PoseStamped at (x, y, z), turned by `yaw` about +z or by `quaternion` (x, y, z, w)."""
    msg = PoseStamped()
    if stamp is not None:
        msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = float(x), float(y), float(z)
    q = quaternion if quaternion is not None else yaw_to_quaternion(0.0 if yaw is None else yaw)
    o = msg.pose.orientation
    o.x, o.y, o.z, o.w = (float(c) for c in q)
    return msg
