"""Write a rendered sequence in a benchmark's own on-disk layout (KITTI, EuRoC, TUM RGB-D, ICL-NUIM).

The TartanAir layout is written by :mod:`.writer`; this module adds the other four, each with
its exact file names, timestamp convention, calibration files and ground-truth format and frame,
so that :mod:`autoloop.data.benchmarks` reads them like the real thing:

==========  =====================================================================================
kitti       ``sequences/NN/image_2/%06d.png`` (colour), ``calib.txt`` (P0-P3 = K [I | t_k] with
            KITTI's rectified baselines, Tr), ``times.txt`` (%e seconds, 9.65 Hz),
            ``poses/NN.txt`` = **cam0** poses (the rendered image_2 camera moved by -t_2)
euroc       ``<seq>/mav0/cam0/data/<ns>.png`` (grey, **radial-tangential distortion applied**),
            ``cam0/data.csv``, ``cam0/sensor.yaml`` (EuRoC's real cam0 T_BS, intrinsics,
            distortion), ``state_groundtruth_estimate0/data.csv`` = **body** poses
            ``T_W_B = T_W_C T_BS^-1`` at 200 Hz (images 20 Hz; rows between frames interpolated)
tum         ``<seq>/rgb/<t>.png`` (**fr1 distortion applied**), ``rgb.txt``, ``groundtruth.txt``
            (4-decimal seconds at the image times, colour camera)
icl-nuim    ``<seq>/rgb/<i>.png``, ``depth/<i>.png`` (uint16, 5000 per metre),
            ``associations.txt``, ``livingRoomK.gt.freiburg`` (frame index; camera y **up**,
            world y flipped, as ICL-NUIM's files: ``F C F`` with ``F = diag(1, -1, 1)``)
==========  =====================================================================================

Intrinsics are the benchmark's own, scaled from its native image size to the rendered
``width x height`` (distortion coefficients are resolution-free). Where the benchmark keeps its
calibration outside the sequence (TUM, ICL-NUIM, TartanAir) and the rendered size differs from
the native one, ``autoloop_calibration.txt`` holds the scaled calibration (the readers'
``calibration_override_file``). Every sequence also gets ``depth_autoloop/<image stem>.npy``:
float32 z-depth in metres of the *undistorted* (pinhole K) image, for the oracle, and beside it
the renderer's truth keyed by image name (``oracle_camera_to_world.txt``: ``<stem> tx ty tz qx qy
qz qw``, the rendered camera-to-world; ``oracle_intrinsics.txt``: ``fx fy cx cy`` of the pinhole
image before any crop), so the oracle check does not go through the reader it checks.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from autoloop.data.image_stream import Calibration
from autoloop.data.synthetic.output import render_frames, save_depth, write_png
from autoloop.geometry.pose_rows import matrices_to_pose_rows, pose_rows_to_matrices

__all__ = ["LAYOUTS", "NATIVE_CAMERAS", "layout_calibration", "default_sequence_name", "write_layout",
           "EUROC_T_BS", "KITTI_BASELINES", "frame_timestamps", "write_renderer_truth"]

LAYOUTS = ("tartanair", "kitti", "euroc", "tum", "icl-nuim")

#: layout -> (native (width, height), intrinsics fx fy cx cy, distortion or None): the benchmark's camera.
NATIVE_CAMERAS = {
    "tartanair": ((640, 480), (320.0, 320.0, 320.0, 240.0), None),
    "kitti": ((1241, 376), (718.856, 718.856, 607.1928, 185.2157), None),  # sequences 00-02
    "euroc": ((752, 480), (458.654, 457.296, 367.215, 248.375),
              (-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05)),  # cam0/sensor.yaml
    "tum": ((640, 480), (517.3, 516.5, 318.6, 255.3), (0.2624, -0.9531, -0.0054, 0.0026, 1.1633)),  # fr1
    "icl-nuim": ((640, 480), (481.2, 480.0, 319.5, 239.5), None),
}

#: EuRoC cam0 extrinsics T_BS (camera -> body), from every sequence's mav0/cam0/sensor.yaml.
EUROC_T_BS = np.array([
    [0.0148655429818, -0.999880929698, 0.00414029679422, -0.0216401454975],
    [0.999557249008, 0.0149672133247, 0.025715529948, -0.064676986768],
    [-0.0257744366974, 0.00375618835797, 0.999660727178, 0.00981073058949],
    [0.0, 0.0, 0.0, 1.0],
])

#: KITTI 00-02 rectified cameras: t_k = K^-1 P_k[:, 3] (cam0 -> camera k translation, metres),
#: from the fourth columns of P0-P3 in their calib.txt (P1: -386.1448, 0, 0; P2: 45.38225,
#: -0.1130887, 0.003779761; P3: -337.2877, 2.369057, 0.004915215).
KITTI_BASELINES = {
    "P0": np.zeros(3),
    "P1": np.array([-386.1448, 0.0, 0.0]),
    "P2": np.array([45.38225, -0.1130887, 0.003779761]),
    "P3": np.array([-337.2877, 2.369057, 0.004915215]),
}

_DEFAULT_NAMES = {
    "kitti": [f"{i:02d}" for i in range(22)],
    "euroc": ["MH_01_easy", "MH_02_easy", "MH_03_medium", "MH_04_difficult", "MH_05_difficult", "V1_01_easy",
              "V1_02_medium", "V1_03_difficult", "V2_01_easy", "V2_02_medium", "V2_03_difficult"],
    "tum": [f"rgbd_dataset_freiburg1_{s}" for s in ("xyz", "desk", "desk2", "floor", "plant", "room", "rpy",
                                                    "teddy", "360")],
    "icl-nuim": [f"living_room_traj{k}_frei_png" for k in range(4)] + [f"traj{k}_frei_png" for k in range(4)],
}

_EUROC_T0_NS = 1403636579763555584  # MH_01_easy's first cam0 time
_EUROC_FRAME_NS = 50_000_000  # 20 Hz
_EUROC_GT_PER_FRAME = 10  # 200 Hz ground truth
_TUM_T0 = 1305031102.1753  # fr1_xyz's first rgb time (to 4 decimals)
_KITTI_DT = 0.103642  # s, KITTI's median frame interval
_FLIP_Y = np.diag([1.0, -1.0, 1.0])


def default_sequence_name(layout: str, index: int) -> str:
    """The benchmark's ``index``-th sequence name (what the readers' default configs look for)."""
    names = _DEFAULT_NAMES[layout]
    if index >= len(names):
        raise ValueError(f"layout {layout!r} has {len(names)} default sequence names; index {index} is too large")
    return names[index]


def layout_calibration(layout: str, width: int, height: int) -> Calibration:
    """The benchmark's raw camera scaled to ``width x height``."""
    (w0, h0), k, distortion = NATIVE_CAMERAS[layout]
    base = Calibration(np.asarray(k), None if distortion is None else np.asarray(distortion))
    return base.scaled(width / w0, height / h0)


def frame_timestamps(layout: str, frames: int) -> np.ndarray:
    """Per-frame timestamps in the layout's own unit, exactly as written: KITTI seconds (``%e``),
    EuRoC int64 nanoseconds, TUM seconds (4 decimals), ICL-NUIM / TartanAir frame indices."""
    i = np.arange(frames)
    if layout == "kitti":
        return np.array([float(f"{v:e}") for v in i * _KITTI_DT])
    if layout == "euroc":
        return _EUROC_T0_NS + i.astype(np.int64) * _EUROC_FRAME_NS
    if layout == "tum":
        return np.array([float(f"{_TUM_T0 + v / 30.0:.4f}") for v in i])
    return i.astype(np.float64)


# ----------------------------------------------------------------------------------- helpers


def _slerp_rows(poses: np.ndarray, per_interval: int) -> np.ndarray:
    """Poses densified by ``per_interval``: linear translation, spherical rotation interpolation."""
    if len(poses) < 2 or per_interval == 1:
        return poses.copy()
    out = []
    for a, b in zip(poses[:-1], poses[1:]):
        qa, qb = a[3:], b[3:] * (1.0 if np.dot(a[3:], b[3:]) >= 0 else -1.0)
        angle = np.arccos(np.clip(np.dot(qa, qb), -1.0, 1.0))
        for k in range(per_interval):
            s = k / per_interval
            if angle < 1e-9:
                q = qa
            else:
                q = (np.sin((1 - s) * angle) * qa + np.sin(s * angle) * qb) / np.sin(angle)
            out.append(np.concatenate([(1 - s) * a[:3] + s * b[:3], q / np.linalg.norm(q)]))
    out.append(poses[-1])
    return np.asarray(out)


def _fmt(values) -> str:
    return " ".join(f"{v:.12e}" for v in values)


# ----------------------------------------------------------------------------------- layouts


def _write_kitti(scene, folder: Path, calibration: Calibration, compression: int, progress: bool,
                 poses_file: Path) -> None:
    (folder / "image_2").mkdir(parents=True)
    depth_dir = folder / "depth_autoloop"
    depth_dir.mkdir()
    k = calibration.camera_matrix()
    fx0 = NATIVE_CAMERAS["kitti"][1][0]
    k0 = np.array([[fx0, 0, NATIVE_CAMERAS["kitti"][1][2]], [0, NATIVE_CAMERAS["kitti"][1][1],
                                                             NATIVE_CAMERAS["kitti"][1][3]], [0, 0, 1]])
    lines = []
    offsets = {}
    for row, column in KITTI_BASELINES.items():
        offsets[row] = np.linalg.solve(k0, column)  # t_k, metres: resolution-free
        lines.append(f"{row}: " + _fmt(np.concatenate([k, (k @ offsets[row])[:, None]], axis=1).reshape(-1)))
    # Tr (velodyne -> cam0): axis permutation and lever arm of the KITTI rig; the readers do not use it
    tr = np.array([[0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -1.0, -0.08], [1.0, 0.0, 0.0, -0.27]])
    lines.append("Tr: " + _fmt(tr.reshape(-1)))
    (folder / "calib.txt").write_text("\n".join(lines) + "\n")
    stamps = frame_timestamps("kitti", len(scene.camera_to_world))
    (folder / "times.txt").write_text("".join(f"{t:e}\n" for t in stamps))
    # the rendered camera is image_2; poses/NN.txt holds cam0: C0 = C2 [I | t_2]
    shift = np.eye(4)
    shift[:3, 3] = offsets["P2"]
    cam0 = pose_rows_to_matrices(scene.camera_to_world) @ shift
    from autoloop.utils.io import atomic_write_text

    poses_file.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(poses_file, "".join(_fmt(m[:3].reshape(-1)) + "\n" for m in cam0))

    def frame(i, image, depth):
        write_png(folder / "image_2" / f"{i:06d}.png", image, compression)
        save_depth(depth_dir, f"{i:06d}", depth)

    render_frames(scene, calibration.intrinsics, frame, progress,
                  distortion=calibration.distortion if calibration.has_distortion else None)
    return [f"{i:06d}" for i in range(len(stamps))]


def _write_euroc(scene, folder: Path, calibration: Calibration, compression: int, progress: bool) -> None:
    cam = folder / "mav0" / "cam0"
    gt = folder / "mav0" / "state_groundtruth_estimate0"
    (cam / "data").mkdir(parents=True)
    gt.mkdir(parents=True)
    depth_dir = folder / "depth_autoloop"
    depth_dir.mkdir()
    n = len(scene.camera_to_world)
    stamps = frame_timestamps("euroc", n)
    (cam / "data.csv").write_text("#timestamp [ns],filename\n" + "".join(f"{t},{t}.png\n" for t in stamps))
    fx, fy, cx, cy = (float(v) for v in calibration.intrinsics)
    t_bs = ",\n         ".join(", ".join(repr(float(v)) for v in row) for row in EUROC_T_BS)
    (cam / "sensor.yaml").write_text(
        "%YAML:1.0\n# General sensor definitions.\nsensor_type: camera\ncomment: AutoLoop synthetic cam0\n\n"
        f"# Sensor extrinsics wrt. the body-frame.\nT_BS:\n  cols: 4\n  rows: 4\n  data: [{t_bs}]\n\n"
        "# Camera specific definitions.\nrate_hz: 20\n"
        f"resolution: [{scene.size[0]}, {scene.size[1]}]\ncamera_model: pinhole\n"
        f"intrinsics: [{fx!r}, {fy!r}, {cx!r}, {cy!r}] #fu, fv, cu, cv\n"
        "distortion_model: radial-tangential\n"
        f"distortion_coefficients: [{', '.join(repr(float(v)) for v in calibration.distortion)}]\n"
    )
    (gt / "sensor.yaml").write_text(
        "%YAML:1.0\n# General sensor definitions.\nsensor_type: visual-inertial\n"
        "comment: AutoLoop synthetic ground truth (body frame)\n\nT_BS:\n  cols: 4\n  rows: 4\n"
        "  data: [1.0, 0.0, 0.0, 0.0,\n         0.0, 1.0, 0.0, 0.0,\n         0.0, 0.0, 1.0, 0.0,\n"
        "         0.0, 0.0, 0.0, 1.0]\n"
    )
    # ground truth = body poses T_W_B = T_W_C T_BS^-1 at 200 Hz (frame poses plus interpolated rows)
    body = matrices_to_pose_rows(pose_rows_to_matrices(scene.camera_to_world) @ np.linalg.inv(EUROC_T_BS))
    dense = _slerp_rows(body, _EUROC_GT_PER_FRAME)
    step = _EUROC_FRAME_NS // _EUROC_GT_PER_FRAME
    gt_stamps = stamps[0] + np.arange(len(dense), dtype=np.int64) * step
    header = ("#timestamp, p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m], q_RS_w [], q_RS_x [], q_RS_y [], q_RS_z [], "
              "v_RS_R_x [m s^-1], v_RS_R_y [m s^-1], v_RS_R_z [m s^-1], b_w_RS_S_x [rad s^-1], b_w_RS_S_y [rad s^-1], "
              "b_w_RS_S_z [rad s^-1], b_a_RS_S_x [m s^-2], b_a_RS_S_y [m s^-2], b_a_RS_S_z [m s^-2]\n")
    velocity = np.gradient(dense[:, :3], step * 1e-9, axis=0) if len(dense) > 1 else np.zeros((1, 3))
    rows = []
    for t, p, v in zip(gt_stamps, dense, velocity):
        values = [*p[:3], p[6], p[3], p[4], p[5], *v, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
        rows.append(f"{t}," + ",".join(f"{x:.12f}" for x in values) + "\n")
    (gt / "data.csv").write_text(header + "".join(rows))

    def frame(i, image, depth):
        grey = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)  # EuRoC cameras are monochrome
        write_png(cam / "data" / f"{stamps[i]}.png", grey, compression)
        save_depth(depth_dir, str(stamps[i]), depth)

    render_frames(scene, calibration.intrinsics, frame, progress,
                  distortion=calibration.distortion if calibration.has_distortion else None)
    return [str(t) for t in stamps]


def _write_tum(scene, folder: Path, calibration: Calibration, compression: int, progress: bool, name: str) -> None:
    (folder / "rgb").mkdir(parents=True)
    depth_dir = folder / "depth_autoloop"
    depth_dir.mkdir()
    stamps = frame_timestamps("tum", len(scene.camera_to_world))
    names = [f"{t:.6f}" for t in stamps]
    bag = f"# file: '{name}.bag'\n"
    (folder / "rgb.txt").write_text("# color images\n" + bag + "# timestamp filename\n"
                                    + "".join(f"{s} rgb/{s}.png\n" for s in names))
    (folder / "groundtruth.txt").write_text(
        "# ground truth trajectory\n" + bag + "# timestamp tx ty tz qx qy qz qw\n"
        + "".join(f"{t:.4f} " + " ".join(f"{v:.12f}" for v in p) + "\n" for t, p in zip(stamps, scene.camera_to_world)))

    def frame(i, image, depth):
        write_png(folder / "rgb" / f"{names[i]}.png", image, compression)
        save_depth(depth_dir, names[i], depth)

    render_frames(scene, calibration.intrinsics, frame, progress,
                  distortion=calibration.distortion if calibration.has_distortion else None)
    return names


def _write_icl(scene, folder: Path, calibration: Calibration, compression: int, progress: bool, name: str) -> None:
    from autoloop.data.benchmarks.icl_nuim import ground_truth_name

    (folder / "rgb").mkdir(parents=True)
    (folder / "depth").mkdir()
    depth_dir = folder / "depth_autoloop"
    depth_dir.mkdir()
    n = len(scene.camera_to_world)
    (folder / "associations.txt").write_text("".join(f"{i} depth/{i}.png {i} rgb/{i}.png\n" for i in range(n)))
    # ICL-NUIM's ground truth keeps the renderer's y-up camera in a y-flipped world: F C F
    flip = np.eye(4)
    flip[:3, :3] = _FLIP_Y
    stored = matrices_to_pose_rows(flip @ pose_rows_to_matrices(scene.camera_to_world) @ flip)
    (folder / ground_truth_name(name)).write_text(
        "".join(f"{i} " + " ".join(f"{v:.12f}" for v in p) + "\n" for i, p in enumerate(stored)))

    def frame(i, image, depth):
        write_png(folder / "rgb" / f"{i}.png", image, compression)
        millimetres5 = np.clip(np.round(depth * 5000.0), 0, 65535).astype(np.uint16)  # ICL-NUIM: 5000 per metre
        write_png(folder / "depth" / f"{i}.png", millimetres5, compression)
        save_depth(depth_dir, str(i), depth)

    render_frames(scene, calibration.intrinsics, frame, progress,
                  distortion=calibration.distortion if calibration.has_distortion else None)
    return [str(i) for i in range(n)]


def write_renderer_truth(folder: Path, stems: list[str], camera_to_world: np.ndarray, intrinsics) -> None:
    """The rendered poses by image name and the pinhole intrinsics, in the format of
    :func:`autoloop.data.synthetic.truth.write_oracle_truth` (the oracle reads its truth from here,
    not through the reader under test)."""
    from autoloop.data.synthetic.truth import write_oracle_truth

    write_oracle_truth(folder, stems, camera_to_world, tuple(float(v) for v in intrinsics))


def write_layout(scene, layout: str, folder: Path, width: int, height: int, compression: int = 1,
                 progress: bool = False, kitti_poses_file: Path | None = None, name: str | None = None) -> Calibration:
    """Render ``scene`` into the (new) sequence folder ``folder`` in ``layout``; returns the calibration used.

    ``name`` is the sequence's final folder name (file names derive from it; default ``folder.name``).

    Not atomic by itself: the caller writes into a temporary folder and renames it. For KITTI the
    ground truth goes to ``kitti_poses_file`` (``<root>/poses/NN.txt``, written atomically first).
    """
    calibration = layout_calibration(layout, width, height)
    name = folder.name if name is None else name
    if layout == "kitti":
        if kitti_poses_file is None:
            raise ValueError("write_layout: the kitti layout needs kitti_poses_file")
        stems = _write_kitti(scene, folder, calibration, compression, progress, kitti_poses_file)
    elif layout == "euroc":
        stems = _write_euroc(scene, folder, calibration, compression, progress)
    elif layout == "tum":
        stems = _write_tum(scene, folder, calibration, compression, progress, name)
    elif layout == "icl-nuim":
        stems = _write_icl(scene, folder, calibration, compression, progress, name)
    else:
        raise ValueError(f"write_layout: unknown layout {layout!r}; expected one of {', '.join(LAYOUTS[1:])}")
    write_renderer_truth(folder / "depth_autoloop", stems, scene.camera_to_world, calibration.intrinsics)
    native_size = NATIVE_CAMERAS[layout][0]
    if layout in ("tum", "icl-nuim") and (width, height) != native_size:
        (folder / "autoloop_calibration.txt").write_text(
            "# AutoLoop synthetic data: the benchmark's camera scaled to the rendered size\n" + calibration.to_text())
    return calibration
