"""Message types of handtrack_ros bags: the custom session types and the stream layouts.

The custom types are defined in ``msg_defs/*.msg`` (package ``handtrack_ros``); they are
parsed with ``rosbags.typesys.get_types_from_msg`` and registered once into a
``get_typestore(Stores.ROS2_JAZZY)`` typestore (:func:`typestore`). Writers embed the
definitions in the bag, so a reader that has not registered them (``AnyReader``, another
version of this package) can still decode them.
"""
from __future__ import annotations

from functools import lru_cache
from pathlib import Path
import sys
from typing import Any

import numpy as np
from rosbags.typesys import get_types_from_msg, get_typestore, Stores

from .cdr import FixedLayout
from ..core.model import CONTACT_POINTS, DOF_NAMES, FINGERS, SEGMENTS
from ..ros_conv import wxyz_to_xyzw, xyzw_to_wxyz

__all__ = [
    'PACKAGE', 'IMU', 'MAG', 'POSE_ARRAY', 'POSE_STAMPED', 'JOINT_STATE',
    'SUBJECT', 'LAYOUT', 'INITIAL_POSE', 'ANNOTATION', 'ANNOTATIONS', 'INFO',
    'CUSTOM_TYPES', 'msg_defs_dir', 'custom_type_defs', 'typestore', 'layouts',
    'WORLD_FRAME', 'WCS_FRAME', 'imu_frame',
]

PACKAGE = 'handtrack_ros'
IMU = 'sensor_msgs/msg/Imu'
MAG = 'sensor_msgs/msg/MagneticField'
POSE_ARRAY = 'geometry_msgs/msg/PoseArray'
POSE_STAMPED = 'geometry_msgs/msg/PoseStamped'
JOINT_STATE = 'sensor_msgs/msg/JointState'
SUBJECT = f'{PACKAGE}/msg/SubjectMeasurements'
LAYOUT = f'{PACKAGE}/msg/SensorLayout'
INITIAL_POSE = f'{PACKAGE}/msg/InitialPose'
ANNOTATION = f'{PACKAGE}/msg/ProtocolAnnotation'
ANNOTATIONS = f'{PACKAGE}/msg/ProtocolAnnotations'
INFO = f'{PACKAGE}/msg/SessionInfo'
OPTICAL = f'{PACKAGE}/msg/OpticalReference'
CUSTOM_TYPES = (SUBJECT, LAYOUT, INITIAL_POSE, ANNOTATION, ANNOTATIONS, INFO, OPTICAL)

WORLD_FRAME = 'enu'     # global ENU frame (REP 103), as the live topics name it
WCS_FRAME = 'wcs'       # wrist coordinate system: origin at the wrist centre


def imu_frame(seg: str) -> str:
    """frame_id of a segment's IMU, e.g. 'f2p_imu'."""
    return f'{seg.lower()}_imu'


def msg_defs_dir() -> Path:
    """Directory holding ``*.msg`` (source tree, or share/handtrack_ros/msg_defs installed)."""
    candidates = [Path(__file__).resolve().parents[2] / 'msg_defs',
                  Path(sys.prefix) / 'share' / PACKAGE / 'msg_defs']
    try:
        from ament_index_python.packages import get_package_share_directory
        candidates.append(Path(get_package_share_directory(PACKAGE)) / 'msg_defs')
    except (ImportError, LookupError, ValueError, OSError):   # no ament index here
        pass
    for c in candidates:
        if (c / 'SessionInfo.msg').is_file():
            return c
    raise FileNotFoundError('handtrack_ros message definitions (msg_defs/*.msg) not found in '
                            + ', '.join(str(c) for c in candidates))


@lru_cache(maxsize=1)
def custom_type_defs() -> dict[str, Any]:
    """Parsed definitions of the custom types (msgtype -> rosbags parse tree)."""
    typs: dict[str, Any] = {}
    for name in CUSTOM_TYPES:
        path = msg_defs_dir() / (name.rsplit('/', 1)[1] + '.msg')
        typs.update(get_types_from_msg(path.read_text(encoding='utf-8'), name))
    return typs


@lru_cache(maxsize=1)
def typestore() -> Any:
    """The ROS 2 Jazzy typestore with the handtrack_ros session types registered."""
    ts = get_typestore(Stores.ROS2_JAZZY)
    ts.register(custom_type_defs())
    return ts


# ---------------------------------------------------------------------- stream layouts
def _header(ts: Any, sec: int, nsec: int, frame: str) -> Any:
    T = ts.types['builtin_interfaces/msg/Time']
    H = ts.types['std_msgs/msg/Header']
    return H(stamp=T(sec=sec, nanosec=nsec), frame_id=frame)


def _poses(ts: Any, v: np.ndarray) -> list[Any]:
    P = ts.types['geometry_msgs/msg/Pose']
    Pt = ts.types['geometry_msgs/msg/Point']
    Q = ts.types['geometry_msgs/msg/Quaternion']
    return [P(position=Pt(x=r[0], y=r[1], z=r[2]),
              orientation=Q(x=r[3], y=r[4], z=r[5], w=r[6]))
            for r in v.reshape(-1, 7)]


def _pose_values(poses: Any) -> np.ndarray:
    return np.array([[p.position.x, p.position.y, p.position.z, p.orientation.x,
                      p.orientation.y, p.orientation.z, p.orientation.w] for p in poses],
                    dtype=np.float64).reshape(-1)


def _imu_layout(ts: Any, frame: str) -> FixedLayout:
    Imu = ts.types[IMU]
    Q = ts.types['geometry_msgs/msg/Quaternion']
    V = ts.types['geometry_msgs/msg/Vector3']

    def build(sec: int, nsec: int, v: np.ndarray) -> Any:
        return Imu(header=_header(ts, sec, nsec, frame),
                   orientation=Q(x=v[0], y=v[1], z=v[2], w=v[3]),
                   orientation_covariance=v[4:13].copy(),
                   angular_velocity=V(x=v[13], y=v[14], z=v[15]),
                   angular_velocity_covariance=v[16:25].copy(),
                   linear_acceleration=V(x=v[25], y=v[26], z=v[27]),
                   linear_acceleration_covariance=v[28:37].copy())

    def extract(m: Any) -> np.ndarray:
        o, g, a = m.orientation, m.angular_velocity, m.linear_acceleration
        return np.concatenate([[o.x, o.y, o.z, o.w], m.orientation_covariance,
                               [g.x, g.y, g.z], m.angular_velocity_covariance,
                               [a.x, a.y, a.z], m.linear_acceleration_covariance])

    defaults = np.zeros(37)
    defaults[4] = -1.0   # orientation not reported (REP 145)
    return FixedLayout(ts, IMU, build, extract, 37,
                       {'gyr': (13, 3), 'acc': (25, 3), 'orientation_covariance': (4, 9)},
                       defaults)


def _mag_layout(ts: Any, frame: str) -> FixedLayout:
    Mag = ts.types[MAG]
    V = ts.types['geometry_msgs/msg/Vector3']

    def build(sec: int, nsec: int, v: np.ndarray) -> Any:
        return Mag(header=_header(ts, sec, nsec, frame),
                   magnetic_field=V(x=v[0], y=v[1], z=v[2]),
                   magnetic_field_covariance=v[3:12].copy())

    def extract(m: Any) -> np.ndarray:
        f = m.magnetic_field
        return np.concatenate([[f.x, f.y, f.z], m.magnetic_field_covariance])

    return FixedLayout(ts, MAG, build, extract, 12, {'mag': (0, 3)})


def _pose_array_layout(ts: Any, frame: str, n: int) -> FixedLayout:
    PA = ts.types[POSE_ARRAY]

    def build(sec: int, nsec: int, v: np.ndarray) -> Any:
        return PA(header=_header(ts, sec, nsec, frame), poses=_poses(ts, v))

    def extract(m: Any) -> np.ndarray:
        return _pose_values(m.poses)

    return FixedLayout(ts, POSE_ARRAY, build, extract, 7 * n,
                       {'poses': (0, 7 * n)})


def _pose_stamped_layout(ts: Any, frame: str) -> FixedLayout:
    PS = ts.types[POSE_STAMPED]

    def build(sec: int, nsec: int, v: np.ndarray) -> Any:
        return PS(header=_header(ts, sec, nsec, frame), pose=_poses(ts, v)[0])

    def extract(m: Any) -> np.ndarray:
        return _pose_values([m.pose])

    return FixedLayout(ts, POSE_STAMPED, build, extract, 7, {'poses': (0, 7)})


def _joint_state_layout(ts: Any) -> FixedLayout:
    JS = ts.types[JOINT_STATE]
    names = list(DOF_NAMES)

    def build(sec: int, nsec: int, v: np.ndarray) -> Any:
        return JS(header=_header(ts, sec, nsec, ''), name=names, position=v.copy(),
                  velocity=np.zeros(0), effort=np.zeros(0))

    def extract(m: Any) -> np.ndarray:
        if list(m.name) != names:
            raise ValueError('joint_states: joint names differ from DOF_NAMES')
        return np.asarray(m.position, dtype=np.float64)

    return FixedLayout(ts, JOINT_STATE, build, extract, len(names),
                       {'position': (0, len(names))})


@lru_cache(maxsize=1)
def layouts() -> dict[str, FixedLayout]:
    """Layouts by topic (relative name, without namespace) of every stream topic."""
    ts = typestore()
    out: dict[str, FixedLayout] = {}
    for seg in SEGMENTS:
        s = seg.lower()
        out[f'{s}/imu/data_raw'] = _imu_layout(ts, imu_frame(seg))
        out[f'{s}/imu/mag'] = _mag_layout(ts, imu_frame(seg))
    out['truth/segment_poses'] = _pose_array_layout(ts, WCS_FRAME, len(SEGMENTS))
    out['truth/fingertips'] = _pose_array_layout(ts, WCS_FRAME, len(FINGERS))
    out['truth/contacts'] = _pose_array_layout(ts, WCS_FRAME,
                                               len(FINGERS) * len(CONTACT_POINTS))
    out['truth/joint_states'] = _joint_state_layout(ts)
    out['truth/wcs_pose'] = _pose_stamped_layout(ts, WORLD_FRAME)
    return out


def poses_to_values(pos: np.ndarray, quat_wxyz: np.ndarray | None) -> np.ndarray:
    """(N, k, 7) Pose values (x, y, z, qx, qy, qz, qw) from positions and [w,x,y,z] quaternions
    (identity orientation when ``quat_wxyz`` is None)."""
    pos = np.asarray(pos, dtype=np.float64)
    out = np.empty(pos.shape[:-1] + (7,))
    out[..., :3] = pos
    if quat_wxyz is None:
        out[..., 3:6] = 0.0
        out[..., 6] = 1.0
    else:
        out[..., 3:] = wxyz_to_xyzw(quat_wxyz)
    return out


def values_to_poses(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Positions (..., 3) and [w,x,y,z] quaternions (..., 4) from Pose values (..., 7)."""
    return v[..., :3].copy(), xyzw_to_wxyz(v[..., 3:7])
