"""Small rigid-body and box helpers shared by the simulator, targets, metrics and runtime."""

from __future__ import annotations

import numpy as np

ROTATION_TOLERANCE = 1e-3  # |R^T R - I| and |det R - 1| allowed in a rigid transform


def wrap_angle(angle: np.ndarray | float) -> np.ndarray:
    """Wrap angles to [-pi, pi)."""
    return (np.asarray(angle) + np.pi) % (2 * np.pi) - np.pi


def transform_points(transform: np.ndarray, xyz: np.ndarray) -> np.ndarray:
    """Apply a 4x4 transform to (N, 3) points."""
    return xyz @ transform[:3, :3].T + transform[:3, 3]


def yaw_pose(x: float, y: float, yaw: float, z: float = 0.0) -> np.ndarray:
    """4x4 pose of a frame at (x, y, z) rotated by yaw about z."""
    c, s = np.cos(yaw), np.sin(yaw)
    pose = np.eye(4)
    pose[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    pose[:3, 3] = [x, y, z]
    return pose


def matrix_from_quaternion(quat: np.ndarray) -> np.ndarray:
    """3x3 rotation of an (x, y, z, w) quaternion, normalised first (its norm must not be 0)."""
    x, y, z, w = np.asarray(quat, dtype=np.float64) / np.linalg.norm(quat)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def quaternion_from_matrix(rotation: np.ndarray) -> tuple[float, float, float, float]:
    """(x, y, z, w) unit quaternion with w >= 0 of a 3x3 rotation matrix (Shepperd's method: from the trace or
    the largest diagonal entry, so that no division is by a small number)."""
    r = np.asarray(rotation, dtype=np.float64)
    trace = r[0, 0] + r[1, 1] + r[2, 2]
    if trace > 0:
        s = 2.0 * np.sqrt(1.0 + trace)
        q = ((r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s, s / 4)
    elif r[0, 0] >= r[1, 1] and r[0, 0] >= r[2, 2]:
        s = 2.0 * np.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2])
        q = (s / 4, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s, (r[2, 1] - r[1, 2]) / s)
    elif r[1, 1] >= r[2, 2]:
        s = 2.0 * np.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2])
        q = ((r[0, 1] + r[1, 0]) / s, s / 4, (r[1, 2] + r[2, 1]) / s, (r[0, 2] - r[2, 0]) / s)
    else:
        s = 2.0 * np.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1])
        q = ((r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, s / 4, (r[1, 0] - r[0, 1]) / s)
    v = np.array(q) / np.linalg.norm(q)
    v = -v if v[3] < 0 else v
    return float(v[0]), float(v[1]), float(v[2]), float(v[3])


def slerp(q0: np.ndarray, q1: np.ndarray, a: float) -> np.ndarray:
    """The unit quaternion a of the way from q0 to q1 along the shorter arc (a in [0, 1])."""
    q0, q1 = np.asarray(q0, dtype=np.float64), np.asarray(q1, dtype=np.float64)
    dot = float(np.dot(q0, q1))
    if dot < 0:  # q and -q are one rotation: take the shorter way round
        q1, dot = -q1, -dot
    angle = np.arccos(min(dot, 1.0))
    if angle < 1e-9:
        return q0
    q = (np.sin((1 - a) * angle) * q0 + np.sin(a * angle) * q1) / np.sin(angle)
    return q / np.linalg.norm(q)


def relative_pose(prev_pose: np.ndarray, cur_pose: np.ndarray) -> np.ndarray:
    """`prev_from_cur = inv(g_prev) @ g_cur`: maps current vehicle coordinates into the previous frame."""
    return np.linalg.inv(prev_pose) @ cur_pose


def transform_boxes(transform: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """Move (N, 7) boxes by a 4x4 transform whose rotation is about z."""
    out = boxes.copy()
    out[:, :3] = transform_points(transform, boxes[:, :3])
    yaw = np.arctan2(transform[1, 0], transform[0, 0])
    out[:, 6] = wrap_angle(boxes[:, 6] + yaw)
    return out


def points_in_boxes(xyz: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """(N, M) bool: point n inside box m (heading-only rotation, z centre, half-open faces excluded)."""
    if len(boxes) == 0 or len(xyz) == 0:
        return np.zeros((len(xyz), len(boxes)), dtype=bool)
    d = xyz[:, None, :3] - boxes[None, :, :3]  # (N, M, 3)
    c, s = np.cos(boxes[:, 6]), np.sin(boxes[:, 6])
    local_x = d[..., 0] * c + d[..., 1] * s
    local_y = -d[..., 0] * s + d[..., 1] * c
    return ((np.abs(local_x) < boxes[:, 3] / 2) & (np.abs(local_y) < boxes[:, 4] / 2)
            & (np.abs(d[..., 2]) < boxes[:, 5] / 2))


def box_corners_bev(boxes: np.ndarray) -> np.ndarray:
    """(N, 4, 2) BEV corners, counter-clockwise, of (N, 7) boxes."""
    c, s = np.cos(boxes[:, 6]), np.sin(boxes[:, 6])
    half = np.stack([boxes[:, 3], boxes[:, 4]], axis=1) / 2
    signs = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]], dtype=float)
    local = signs[None] * half[:, None]  # (N, 4, 2)
    rot = np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)  # (N, 2, 2)
    return np.einsum("nij,nkj->nki", rot, local) + boxes[:, None, :2]


SIZE_BUCKETS = ("large", "medium", "small")


def size_bucket(boxes: np.ndarray) -> np.ndarray:
    """Vehicle size bucket by largest dimension: 0 large (> 7 m), 1 medium (4-7 m), 2 small (< 4 m)."""
    largest = boxes[:, 3:6].max(axis=1) if len(boxes) else np.zeros(0)
    return np.where(largest > 7.0, 0, np.where(largest >= 4.0, 1, 2)).astype(np.int32)


def rigid_problem(pose: np.ndarray) -> str | None:
    """What keeps a float array from being a rigid 4x4 transform, or None if it is one: the one check of
    every pose and extrinsic the runtime takes."""
    if pose.shape != (4, 4):
        return f"shape {pose.shape}"
    if not np.isfinite(pose).all():
        return "non-finite values"
    if np.abs(pose[3] - [0, 0, 0, 1]).max() > 1e-6:
        return f"last row {pose[3].tolist()}, not [0, 0, 0, 1]"
    rotation = pose[:3, :3]
    error = float(np.abs(rotation.T @ rotation - np.eye(3)).max())
    if error > ROTATION_TOLERANCE:
        return f"a rotation that is not orthonormal (|R^T R - I| = {error:.3g} > {ROTATION_TOLERANCE})"
    det = float(np.linalg.det(rotation))
    if abs(det - 1) > ROTATION_TOLERANCE:
        return f"a rotation of determinant {det:.3g}, not +1"
    return None
