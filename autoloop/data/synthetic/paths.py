"""Camera paths: generated revisiting curves and fitted external trajectories.

World frame of the synthetic scenes (the project's camera-axes world, see ``trajectory_io``):
x and z span the floor, y points **down**, the floor is the plane y = 0, so a camera at height h
has y = -h. A camera with yaw psi looks along (sin psi, 0, cos psi); its x axis (right) is
(cos psi, 0, -sin psi) and its y axis points down. Poses are camera-to-world rows
``[tx, ty, tz, qx, qy, qz, qw]``.

Generated paths are axis-aligned curves in the floor plane (the worlds are made of axis-aligned
boxes): rounded rectangles (laps around a block), Gerono figure-eights (the crossing is passed
with headings 90 degrees apart), stadiums (there and back along one corridor, U-turns inside it)
and straight lines. Positions are sampled every ``speed`` metres of arc length.
"""

from __future__ import annotations

import math

import numpy as np

from autoloop.geometry.pose_rows import matrix_to_quaternion, quaternion_to_matrix

__all__ = ["generate_path", "fit_trajectory", "poses_from_heading", "path_positions_2d"]

_DENSE_STEP = 0.01  # spacing (m) of the dense polylines that curves are resampled from


def _rotation_y(angle: np.ndarray) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    z, o = np.zeros_like(angle), np.ones_like(angle)
    return np.stack([np.stack([c, z, s], -1), np.stack([z, o, z], -1), np.stack([-s, z, c], -1)], -2)


def _rotation_x(angle: np.ndarray) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    z, o = np.zeros_like(angle), np.ones_like(angle)
    return np.stack([np.stack([o, z, z], -1), np.stack([z, c, -s], -1), np.stack([z, s, c], -1)], -2)


def _rotation_z(angle: np.ndarray) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    z, o = np.zeros_like(angle), np.ones_like(angle)
    return np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1), np.stack([z, z, o], -1)], -2)


def poses_from_heading(positions: np.ndarray, yaw: np.ndarray, pitch: np.ndarray, roll: np.ndarray) -> np.ndarray:
    """Camera-to-world rows from positions and yaw (about world y), pitch (camera x), roll (camera z).

    Args:
        positions: ``(N, 3)`` camera centres.
        yaw, pitch, roll: ``(N,)`` radians; ``R = R_y(yaw) R_x(pitch) R_z(roll)``.

    Returns:
        ``(N, 7)`` float64 pose rows.
    """
    rot = _rotation_y(yaw) @ _rotation_x(pitch) @ _rotation_z(roll)
    return np.concatenate([positions, matrix_to_quaternion(rot)], axis=1)


# --------------------------------------------------------------------------- dense 2-D curves


def _arc(center, radius, start, stop) -> np.ndarray:
    n = max(2, int(abs(stop - start) * radius / _DENSE_STEP))
    a = np.linspace(start, stop, n, endpoint=False)
    return np.stack([center[0] + radius * np.cos(a), center[1] + radius * np.sin(a)], -1)


def _segment(p, q) -> np.ndarray:
    n = max(2, int(math.dist(p, q) / _DENSE_STEP))
    t = np.linspace(0.0, 1.0, n, endpoint=False)[:, None]
    return np.asarray(p) * (1 - t) + np.asarray(q) * t


def _rounded_rectangle(width: float, depth: float, radius: float) -> np.ndarray:
    """Closed counter-clockwise (in x-z) rounded rectangle centred at 0: ``(K, 2)`` points."""
    hw, hd, r = width / 2, depth / 2, radius
    parts = [
        _segment((-hw + r, -hd), (hw - r, -hd)),
        _arc((hw - r, -hd + r), r, -math.pi / 2, 0.0),
        _segment((hw, -hd + r), (hw, hd - r)),
        _arc((hw - r, hd - r), r, 0.0, math.pi / 2),
        _segment((hw - r, hd), (-hw + r, hd)),
        _arc((-hw + r, hd - r), r, math.pi / 2, math.pi),
        _segment((-hw, hd - r), (-hw, -hd + r)),
        _arc((-hw + r, -hd + r), r, math.pi, 1.5 * math.pi),
    ]
    return np.concatenate(parts)


def _figure_eight(a: float, b: float) -> np.ndarray:
    """Closed lemniscate of Gerono ``x = a sin t, z = b sin t cos t``: ``(K, 2)`` points."""
    n = max(400, int(4 * (a + b) / _DENSE_STEP))
    t = np.linspace(0.0, 2 * math.pi, n, endpoint=False)
    return np.stack([a * np.sin(t), b * np.sin(t) * np.cos(t)], -1)


def _stadium(length: float, radius: float) -> np.ndarray:
    """Closed stadium: two parallel lanes ``2 radius`` apart joined by semicircles."""
    h = length / 2
    return np.concatenate([
        _segment((-h, -radius), (h, -radius)),
        _arc((h, 0.0), radius, -math.pi / 2, math.pi / 2),
        _segment((h, radius), (-h, radius)),
        _arc((-h, 0.0), radius, math.pi / 2, 1.5 * math.pi),
    ])


def _curve_length(points: np.ndarray, closed: bool) -> float:
    steps = np.diff(np.concatenate([points, points[:1]]) if closed else points, axis=0)
    return float(np.linalg.norm(steps, axis=1).sum())


def _sample_curve(points: np.ndarray, closed: bool, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Positions and unit tangents ``(N, 2)`` at arc lengths ``s`` (wrapped for closed curves)."""
    pts = np.concatenate([points, points[:1]]) if closed else points
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    length = cum[-1]
    s = np.mod(s, length) if closed else np.clip(s, 0.0, length)
    pos = np.stack([np.interp(s, cum, pts[:, 0]), np.interp(s, cum, pts[:, 1])], -1)
    # tangent by a central difference over +-5 cm of arc length (curves are smooth at that scale)
    h = 0.05
    ahead, behind = s + h, s - h
    if closed:
        ahead, behind = np.mod(ahead, length), np.mod(behind, length)
    else:
        ahead, behind = np.clip(ahead, 0.0, length), np.clip(behind, 0.0, length)
    pa = np.stack([np.interp(ahead, cum, pts[:, 0]), np.interp(ahead, cum, pts[:, 1])], -1)
    pb = np.stack([np.interp(behind, cum, pts[:, 0]), np.interp(behind, cum, pts[:, 1])], -1)
    tangent = pa - pb
    tangent /= np.maximum(np.linalg.norm(tangent, axis=1, keepdims=True), 1e-12)
    return pos, tangent


def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3 - 2 * x)


def _curve_for(kind: str, lap_length: float, clearance: float, min_inner: float, rng: np.random.Generator):
    """Dense curve ``(K, 2)`` and closedness for a path kind, sized to ``lap_length`` when possible."""
    if kind in ("loop", "revisit"):
        aspect = rng.uniform(1.0, 1.8)
        rho = rng.uniform(0.25, 0.45)  # corner radius / depth
        depth = lap_length / (2 * aspect + 2 - 8 * rho + 2 * math.pi * rho)
        min_depth = min_inner + 2 * clearance
        if depth < min_depth:
            # too short for that shape: the shortest lap around the smallest block is a circle
            depth, aspect, rho = min_depth, 1.0, 0.5
        return _rounded_rectangle(aspect * depth, depth, rho * depth), True
    if kind == "figure8":
        ratio = rng.uniform(0.85, 1.2)
        unit = _curve_length(_figure_eight(1.0, ratio), True)
        # each lobe (a wide, about ratio * a tall) must hold a block clear of the path
        a = max(lap_length / unit, (min_inner + 2 * clearance) * 1.1 / min(1.0, ratio))
        return _figure_eight(a, ratio * a), True
    if kind == "back_and_forth":
        radius = max(0.5, 0.8 * clearance)  # < clearance: nothing is placed between the two lanes
        length = max((lap_length - 2 * math.pi * radius) / 2, 2.0 * clearance + 1.0)
        return _stadium(length, radius), True
    if kind == "straight":
        length = max(lap_length, 1.0)
        return np.stack([np.zeros(2), np.array([0.0, length])]), False
    raise ValueError(f"unknown path type {kind!r}")


def generate_path(kind: str, frames: int, speed: float, laps: int, camera_height: float, clearance: float,
                  wobble: float, rng: np.random.Generator, min_inner: float = 1.0) -> np.ndarray:
    """Camera-to-world poses along a generated path, centred at the world origin.

    Args:
        kind: 'loop', 'figure8', 'back_and_forth', 'revisit' or 'straight'.
        frames: number of poses N.
        speed: metres per frame along the path.
        laps: times a closed path is travelled in ``frames`` frames (sets its size).
        camera_height: height above the floor (y = -camera_height).
        clearance: obstacle clearance the world will keep (sets minimum sizes).
        wobble: scale of the smooth head motion (0 = none).
        rng: random generator (start point, direction, shape ratios, wobble phases).
        min_inner: smallest width of the block a closed path goes around.

    Returns:
        ``(N, 7)`` float64 pose rows.
    """
    total = frames * speed
    if kind == "revisit":
        laps = max(laps, 2)  # the revisit happens on the second lap
    closed_length = total / laps if kind != "straight" else total
    curve, closed = _curve_for(kind, closed_length, clearance, min_inner, rng)
    if closed:
        quarter_turns = int(rng.integers(4))  # axis-aligned rotation of the whole curve
        rot = np.array([[0.0, -1.0], [1.0, 0.0]])
        curve = curve @ np.linalg.matrix_power(rot, quarter_turns).T
        if rng.random() < 0.5:
            curve = curve[::-1].copy()  # travel clockwise
        start = rng.uniform(0.0, _curve_length(curve, True))
    else:
        if rng.random() < 0.5:
            curve = curve[:, ::-1].copy()  # along x instead of z
        curve = curve * rng.choice([-1.0, 1.0])
        start = 0.0
    s = start + speed * np.arange(frames, dtype=np.float64)
    pos2, tangent = _sample_curve(curve, closed, s)
    heading = np.arctan2(tangent[:, 0], tangent[:, 1])

    if kind == "revisit":
        # from the second lap on, look sideways (alternating sides), ramping over a few metres
        lap = _curve_length(curve, True)
        travelled = s - start
        offset = np.zeros(frames)
        sign = rng.choice([-1.0, 1.0])
        ramp = min(4.0, lap / 4)
        for k in range(1, int(travelled[-1] // lap) + 1):
            target = sign * rng.uniform(math.radians(35), math.radians(60)) * (1 if k % 2 else -1)
            previous = offset.copy()
            offset = previous + (target - previous) * _smoothstep((travelled - k * lap) / ramp)
        heading = heading + offset

    # smooth head motion: sums of sinusoids in arc length, random phases and wavelengths
    def wave(amplitude):
        lam = rng.uniform(5.0, 14.0, size=2)
        phase = rng.uniform(0, 2 * math.pi, size=2)
        return wobble * amplitude * 0.5 * (np.sin(2 * math.pi * s / lam[0] + phase[0])
                                           + np.sin(2 * math.pi * s / lam[1] + phase[1]))

    yaw = heading + wave(math.radians(4.0))
    pitch = wave(math.radians(3.0))
    roll = wave(math.radians(1.5))
    sway, bob = wave(0.1), wave(0.05)
    right = np.stack([np.cos(heading), -np.sin(heading)], -1)  # (x, z) of the travel-right vector
    xz = pos2 + sway[:, None] * right
    positions = np.stack([xz[:, 0], -camera_height + bob, xz[:, 1]], -1)
    return poses_from_heading(positions, yaw, pitch, roll)


# --------------------------------------------------------------------------- external trajectories

_FORMAT_UP = {"tum": (0.0, 0.0, 1.0), "kitti": (0.0, -1.0, 0.0), "tartanair": (0.0, -1.0, 0.0),
              "euroc": (0.0, 0.0, 1.0)}
_AXES = {"+x": (1.0, 0.0, 0.0), "-x": (-1.0, 0.0, 0.0), "+y": (0.0, 1.0, 0.0), "-y": (0.0, -1.0, 0.0),
         "+z": (0.0, 0.0, 1.0), "-z": (0.0, 0.0, -1.0)}


def _rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Smallest rotation matrix taking unit vector ``a`` to unit vector ``b``."""
    v = np.cross(a, b)
    c = float(np.dot(a, b))
    if c < -1 + 1e-12:  # opposite: rotate by pi about any axis perpendicular to a
        axis = np.cross(a, [1.0, 0.0, 0.0])
        if np.linalg.norm(axis) < 1e-6:
            axis = np.cross(a, [0.0, 1.0, 0.0])
        axis /= np.linalg.norm(axis)
        return 2 * np.outer(axis, axis) - np.eye(3)
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + vx + vx @ vx / (1 + c)


def fit_trajectory(camera_to_world: np.ndarray, fmt: str, up: str, extent: float, camera_height: float,
                   fit: bool = True) -> np.ndarray:
    """Place an external trajectory in the synthetic world frame.

    With ``fit``: a similarity ``x -> s R x + c`` rotates the file's up direction to -y, scales the
    horizontal extent (largest side of the x-z bounding box) to ``extent`` and moves the centre of
    that box to the origin and the lowest camera to ``camera_height`` above the floor y = 0.
    Without ``fit`` the poses are returned unchanged (the world is built around them).

    Args:
        camera_to_world: ``(N, 7)`` rows in camera axes (as the trajectory readers return them).
        fmt: the file format (chooses the up axis when ``up == 'format'``).
        up: 'format', 'camera' or an axis name '+x' ... '-z'.
        extent: target horizontal extent in metres.
        camera_height: height of the lowest camera above the floor.
        fit: apply the similarity.

    Returns:
        ``(N, 7)`` float64 pose rows.
    """
    poses = np.asarray(camera_to_world, dtype=np.float64)
    if not fit:
        return poses.copy()
    rot = quaternion_to_matrix(poses[:, 3:])
    if up == "format":
        up_dir = np.asarray(_FORMAT_UP[fmt])
    elif up == "camera":
        mean_down = rot[:, :, 1].mean(axis=0)
        if np.linalg.norm(mean_down) < 1e-6:
            raise ValueError("trajectory_up='camera': the camera y axes average to zero; give an axis instead")
        up_dir = -mean_down / np.linalg.norm(mean_down)
    else:
        up_dir = np.asarray(_AXES[up])
    align = _rotation_between(up_dir, np.array([0.0, -1.0, 0.0]))
    centres = poses[:, :3] @ align.T
    span = centres.max(axis=0) - centres.min(axis=0)
    horizontal = max(span[0], span[2])
    scale = extent / horizontal if horizontal > 1e-9 else 1.0
    centres = centres * scale
    lo, hi = centres.min(axis=0), centres.max(axis=0)
    offset = np.array([-(lo[0] + hi[0]) / 2, -camera_height - hi[1], -(lo[2] + hi[2]) / 2])
    return np.concatenate([centres + offset, matrix_to_quaternion(align[None] @ rot)], axis=1)


def path_positions_2d(camera_to_world: np.ndarray, max_step: float = 0.25) -> np.ndarray:
    """Floor-plane (x, z) points along the camera path, densified so gaps are <= ``max_step``.

    Used by the world builders to keep obstacles away from every place the camera passes.
    """
    xz = np.asarray(camera_to_world)[:, [0, 2]]
    if len(xz) < 2:
        return xz.copy()
    pieces = []
    for a, b in zip(xz[:-1], xz[1:]):
        n = max(1, int(math.ceil(np.linalg.norm(b - a) / max_step)))
        t = np.arange(n)[:, None] / n
        pieces.append(a * (1 - t) + b * t)
    pieces.append(xz[-1:])
    return np.concatenate(pieces)
