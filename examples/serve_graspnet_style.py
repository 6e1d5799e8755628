"""Wrap a GraspNet-baseline-style model (camera-frame point cloud in, GraspGroup out) as an sbgrasp
remote detector, with every frame conversion spelled out.

Run this in the model's own environment. Beside the model it needs only numpy and the standard
library: if sbgrasp is not installed there, copy ``sbgrasp/detectors/remote_server.py`` next to
this file. Then::

    python examples/serve_graspnet_style.py --port 5757           # serves on 127.0.0.1:5757

and in the sbgrasp environment::

    sbgrasp trials isolated --detector remote:127.0.0.1:5757 --out runs/remote-demo

To develop offline against real trial inputs, run the wrapper on a saved observation file
(the DETECT payload, see the wire format in ``remote_server.py``)::

    python examples/serve_graspnet_style.py --observation obs/trial0000_attempt00.npz

Frames (all right-handed, metres):

- **Camera frame** (OpenCV): x right, y down, z forward into the scene. A depth pixel at column
  u, row v with depth Z is the point ``X = (u - cx) Z / fx, Y = (v - cy) Z / fy, Z`` with
  ``K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]`` (``obs.intrinsics``). GraspNet-1Billion's
  cameras use this same convention, so a GraspNet-baseline model takes this cloud as it is
  (its ``create_point_cloud_from_depth_image`` divides millimetre depth by ``factor_depth``;
  sbgrasp's depth is in metres already).
- **World frame**: z up, the table top at ``obs.workspace_min_m[2]``;
  ``p_world = R_wc p_cam + t_wc`` with ``R_wc = T_world_cam[:3, :3]``, ``t_wc = T_world_cam[:3, 3]``.
  Used here only to crop the workspace (as the GraspNet demo's workspace mask does) and to know
  which way is up; the model never sees it.
- **Grasps out**: GraspNet rows in the camera frame, 17 floats each,
  ``[score, width, height, depth, R (3x3 row-major, 9), t (3), object_id]``: the layout of
  graspnetAPI's ``GraspGroup.grasp_group_array``. The columns of R are the gripper axes in the
  camera frame: x = approach (into the object), y = closing (the fingers at +-width/2 along
  it), z = x cross y; t is the grasp point and the fingertips sit at ``t + depth * x``. width is
  the jaw opening (0..0.10 m). A GraspNet-baseline GraspGroup therefore needs no conversion.
  Other conventions: see :func:`from_opengl_camera`, :func:`from_world_frame` and
  :func:`from_z_approach_gripper` below.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

try:  # installed sbgrasp, or a copy of remote_server.py beside this file
    from sbgrasp.detectors.remote_server import read_observation, serve
except ImportError:  # pragma: no cover - the copied-file case
    from remote_server import read_observation, serve

MAX_WIDTH_M = 0.10       # the gripper's largest opening
GRASP_HEIGHT_M = 0.02    # GraspNet's finger height
NUM_POINTS = 20000       # GraspNet-baseline samples 20k points


# ----------------------------------------------------------------------------- frames


def backproject(depth_m: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Camera-frame points (N, 3) of the valid (> 0) depth pixels: the OpenCV pinhole model."""
    v, u = np.nonzero(depth_m > 0)
    z = depth_m[v, u].astype(np.float64)
    x = (u - K[0, 2]) * z / K[0, 0]
    y = (v - K[1, 2]) * z / K[1, 1]
    return np.stack([x, y, z], axis=1)


def camera_to_world(points_cam: np.ndarray, T_world_cam: np.ndarray) -> np.ndarray:
    """p_world = R_wc p_cam + t_wc."""
    return points_cam @ T_world_cam[:3, :3].T + T_world_cam[:3, 3]


OPENGL_FROM_OPENCV = np.diag([1.0, -1.0, -1.0])  # its own inverse


def from_opengl_camera(rows: np.ndarray) -> np.ndarray:
    """Rows of a model whose camera frame is OpenGL's (x right, y up, z backward) -> OpenCV rows.

    Feed such a model ``points_cam @ OPENGL_FROM_OPENCV.T`` and convert its grasps back with
    this: R_cv = D R_gl, t_cv = D t_gl, D = diag(1, -1, -1).
    """
    out = np.array(rows, dtype=np.float64, copy=True)
    D = OPENGL_FROM_OPENCV
    out[:, 4:13] = (D[None] @ out[:, 4:13].reshape(-1, 3, 3)).reshape(-1, 9)
    out[:, 13:16] = out[:, 13:16] @ D.T
    return out


def from_world_frame(rows: np.ndarray, T_world_cam: np.ndarray) -> np.ndarray:
    """Rows of a model that outputs world-frame grasps -> camera frame:
    R_cam = R_wc^T R_world, t_cam = R_wc^T (t_world - t_wc)."""
    out = np.array(rows, dtype=np.float64, copy=True)
    R_cw = T_world_cam[:3, :3].T
    out[:, 4:13] = (R_cw[None] @ out[:, 4:13].reshape(-1, 3, 3)).reshape(-1, 9)
    out[:, 13:16] = (out[:, 13:16] - T_world_cam[:3, 3]) @ R_cw.T
    return out


def from_z_approach_gripper(poses: np.ndarray, widths: np.ndarray, scores: np.ndarray,
                            base_to_tips_m: float, depth_m: float = 0.02) -> np.ndarray:
    """Rows from 4x4 gripper poses (camera frame) of a model whose gripper frame has z = approach,
    x = closing and its origin at the gripper base, the fingertips ``base_to_tips_m`` ahead along
    z (the convention of several 6-DoF grasp models; check your model's).

    GraspNet axes are (approach, closing, approach x closing) = (z_m, x_m, z_m x x_m = y_m), so
    R = R_m[:, [2, 0, 1]] (a cyclic permutation: still a rotation). The GraspNet grasp point sits
    ``depth`` behind the fingertips: t = t_m + (base_to_tips_m - depth) z_m.
    """
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 4, 4)
    R = poses[:, :3, :3][:, :, [2, 0, 1]]
    t = poses[:, :3, 3] + (base_to_tips_m - depth_m) * poses[:, :3, 2]
    n = len(poses)
    rows = np.zeros((n, 17))
    rows[:, 0] = scores
    rows[:, 1] = np.clip(widths, 0.0, MAX_WIDTH_M)
    rows[:, 2] = GRASP_HEIGHT_M
    rows[:, 3] = depth_m
    rows[:, 4:13] = R.reshape(n, 9)
    rows[:, 13:16] = t
    rows[:, 16] = -1
    return rows


# ----------------------------------------------------------------------------- the model


def stand_in_model(points_cam: np.ndarray, up_cam: np.ndarray) -> np.ndarray:
    """>>> REPLACE THIS WITH YOUR MODEL <<<  (e.g. GraspNet-baseline's ``net(end_points)`` +
    ``pred_decode`` + ``GraspGroup(...).nms().sort_by_score()``, returning
    ``gg.grasp_group_array``).

    Takes a camera-frame cloud, returns GraspGroup-style rows (N, 17) in the camera frame. This
    stand-in is a small real algorithm, not a model: top-down grasps on the highest point
    cluster. It takes the highest point (along ``up_cam``, world up in camera coordinates), the
    top layer of points within 6 cm of it horizontally and 3 cm of it in height, and tries
    closing directions every 15 degrees in the horizontal plane; each one whose jaw opening
    (the layer's extent along it + 1 cm clearance per side) fits the gripper becomes a grasp
    approaching straight down, its fingertips 2 cm below the top, scored by how narrow it is.
    """
    if len(points_cam) < 10:
        return np.zeros((0, 17))
    up = up_cam / np.linalg.norm(up_cam)
    h = points_cam @ up
    top = int(np.argmax(h))
    horiz = points_cam - np.outer(h, up)                     # points projected onto a horizontal plane
    near = np.linalg.norm(horiz - horiz[top], axis=1) < 0.06
    layer = near & (h > h[top] - 0.03)
    cluster = horiz[layer]
    centre = cluster.mean(axis=0)
    # horizontal principal axes of the layer
    q = cluster - centre
    _, _, vt = np.linalg.svd(q, full_matrices=False)
    major = vt[0] - (vt[0] @ up) * up
    major /= np.linalg.norm(major)
    minor = np.cross(up, major)
    approach = -up                                          # straight down
    depth = 0.02
    t = centre + h[top] * up                                # on the top surface, above the centre
    rows = []
    for a in np.deg2rad(np.arange(0.0, 180.0, 15.0)):
        closing = np.cos(a) * minor + np.sin(a) * major     # horizontal, so orthogonal to the approach
        proj = q @ closing
        width = float(proj.max() - proj.min()) + 2 * 0.01
        if width > MAX_WIDTH_M:
            continue
        R = np.stack([approach, closing, np.cross(approach, closing)], axis=1)  # columns x, y, z
        row = np.zeros(17)
        row[0] = 1.0 - width / MAX_WIDTH_M                  # score: narrower is surer
        row[1] = width
        row[2] = GRASP_HEIGHT_M
        row[3] = depth
        row[4:13] = R.reshape(9)                            # row-major
        row[13:16] = t
        row[16] = -1                                        # no object id
        rows.append(row)
    if not rows:
        return np.zeros((0, 17))
    out = np.array(rows)
    return out[np.argsort(-out[:, 0], kind="stable")]


# ----------------------------------------------------------------------------- the wrapper


def graspgroup_rows(gg) -> np.ndarray:
    """(N, 17) rows of a graspnetAPI GraspGroup (``.grasp_group_array``) or of an array."""
    arr = np.asarray(getattr(gg, "grasp_group_array", gg), dtype=np.float64).reshape(-1, 17)
    arr[:, 1] = np.clip(arr[:, 1], 0.0, MAX_WIDTH_M)   # the harness refuses openings past 0.10 m
    return arr


def detect(obs) -> np.ndarray:
    """The served function: an Observation (see remote_server.py) -> (N, 17) camera-frame rows."""
    K = np.asarray(obs.intrinsics, dtype=np.float64)
    T = np.asarray(obs.T_world_cam, dtype=np.float64)
    pts_cam = backproject(np.asarray(obs.depth_m), K)        # the model's input frame
    # crop to the workspace box, table removed (in the world frame, where the box is given)
    pts_world = camera_to_world(pts_cam, T)
    lo = np.asarray(obs.workspace_min_m)
    hi = np.asarray(obs.workspace_max_m)
    keep = np.all((pts_world >= lo) & (pts_world <= hi), axis=1) & (pts_world[:, 2] > lo[2] + 0.005)
    cloud = pts_cam[keep]
    # sample a fixed number of points, seeded by trial and attempt so that a rerun is identical
    rng = np.random.default_rng([max(obs.trial, 0), max(obs.attempt, 0)])
    if len(cloud) > NUM_POINTS:
        cloud = cloud[rng.choice(len(cloud), NUM_POINTS, replace=False)]
    up_cam = T[:3, :3].T @ np.array([0.0, 0.0, 1.0])       # world up in camera coordinates (R_wc^T e_z)
    gg = stand_in_model(cloud, up_cam)
    return graspgroup_rows(gg)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--port", type=int, default=5757)
    ap.add_argument("--host", default="127.0.0.1")
    ap.add_argument("--allow-remote", action="store_true", help="listen on a non-loopback --host (no authentication)")
    ap.add_argument("--observation", help="run once on this observation file and print the grasps, do not serve")
    args = ap.parse_args(argv)
    if args.observation:
        g = detect(read_observation(args.observation))
        np.set_printoptions(precision=4, suppress=True, linewidth=150)
        print(f"{len(g)} grasps (score, width, height, depth, R, t, object_id):")
        print(g[:5])
        return 0
    # inputs=(): the model reads only the depth image, so the harness need not send rgb or the
    # segmentation (half the bytes per attempt); say ("rgb",) if yours colours its cloud
    serve(detect, port=args.port, host=args.host, allow_remote=args.allow_remote,
          name="graspnet-style-example", version="stand-in top-down 1", inputs=())
    return 0


if __name__ == "__main__":
    sys.exit(main())
