"""The GraspNet box gripper and its collision tests (points, meshes, the table plane).

Gripper frame (GraspNet): x = approach, y = closing, z = height; the grasp
point is the origin and the fingertips sit at x = depth. With opening width
``w``, height ``h`` (0.02), finger width ``fw`` (0.01) and palm depth ``db``
(0.02), the boxes are (graspnetAPI ``collision_detection``)::

    left finger   -db < x < depth,          -(w/2 + fw) < y < -w/2,   |z| < h/2
    right finger  -db < x < depth,           w/2 < y < w/2 + fw,      |z| < h/2
    palm          -(db + fw) < x < -db,     -(w/2 + fw) < y < w/2 + fw, |z| < h/2
    inner (the space between the fingers)  -db < x < depth, |y| <= w/2, |z| < h/2

Three ways to test them:

* :func:`point_collisions` -- graspnetAPI's model-based test on point clouds
  (collision = any point in a finger or the palm; empty = fewer than
  ``empty_thresh`` points inside), used by the AP evaluator;
* :func:`probe_rays` + :func:`mesh_collisions` -- ray probes through the boxes
  against watertight meshes (annotation self-collision, scene collision labels);
* :func:`plane_collisions` -- any box corner below a plane (the table top).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class GripperGeometry:
    """Box gripper sizes in metres (graspnetAPI's values)."""

    height_m: float = 0.02
    finger_width_m: float = 0.01
    depth_base_m: float = 0.02

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @property
    def max_reach_m(self) -> float:
        """Distance from the grasp point beyond which no part of the gripper reaches (width <= 0.1, depth <= 0.04)."""
        r = np.hypot(0.05 + self.finger_width_m, self.height_m / 2)
        return float(np.hypot(r, max(0.04, self.depth_base_m + self.finger_width_m)))


DEFAULT_GRIPPER = GripperGeometry()


def _as_grasp_params(R, t, width, depth):
    R = np.asarray(R, dtype=np.float64).reshape(-1, 3, 3)
    t = np.asarray(t, dtype=np.float64).reshape(-1, 3)
    g = len(R)
    w = np.broadcast_to(np.asarray(width, dtype=np.float64), (g,)).copy()
    d = np.broadcast_to(np.asarray(depth, dtype=np.float64), (g,)).copy()
    return R, t, w, d


# ----------------------------------------------------------------------------- point clouds


def surface_points(mesh, voxel_m: float, seed: int = 0, spacing_m: float | None = None) -> np.ndarray:
    """Surface points at ``voxel_m`` voxels (open3d voxel_down_sample of a dense seeded sample)."""
    from sbgrasp.core.open3d_import import load_open3d

    o3d = load_open3d()

    spacing = spacing_m or voxel_m / 4
    n = int(np.clip(mesh.area / spacing ** 2, 2000, 400_000))
    rng = np.random.default_rng(seed)
    areas = np.asarray(mesh.area_faces)
    faces = rng.choice(len(areas), size=n, p=areas / areas.sum())
    tri = np.asarray(mesh.triangles)[faces]
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)
    pts = np.einsum("nk,nkj->nj", np.stack([1 - s, s * (1 - r2), s * r2], axis=1), tri)
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    return np.asarray(pc.voxel_down_sample(voxel_m).points)


def point_collisions(points: np.ndarray, R, t, width, depth, geom: GripperGeometry = DEFAULT_GRIPPER,
                     empty_thresh: int = 10, chunk_elems: int = 4_000_000) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """graspnetAPI's point test for G grasps against one cloud (same frame).

    Returns ``(collision (G,), empty (G,), inner_count (G,))``: collision = some
    point lies in a finger or the palm; empty = fewer than ``empty_thresh``
    points between the fingers. (graspnetAPI counts an empty grasp as colliding;
    callers combine the two.)
    """
    R, t, w, d = _as_grasp_params(R, t, width, depth)
    P = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    G = len(R)
    coll = np.zeros(G, dtype=bool)
    inner = np.zeros(G, dtype=np.int64)
    if G == 0 or len(P) == 0:
        return coll, inner < empty_thresh, inner
    h, fw, db = geom.height_m, geom.finger_width_m, geom.depth_base_m
    step = max(1, chunk_elems // max(1, len(P)))
    for s in range(0, G, step):
        e = min(G, s + step)
        target = np.einsum("gmk,gkj->gmj", P[None, :, :] - t[s:e, None, :], R[s:e])  # points in gripper frame
        x, y, z = target[..., 0], target[..., 1], target[..., 2]
        hw = w[s:e, None] / 2
        dd = d[s:e, None]
        m1 = (z > -h / 2) & (z < h / 2)
        m2 = (x > -db) & (x < dd)
        m3 = y > -(hw + fw)
        m4 = y < -hw
        m5 = y < (hw + fw)
        m6 = y > hw
        m7 = (x > -(db + fw)) & (x < -db)
        left = m1 & m2 & m3 & m4
        right = m1 & m2 & m5 & m6
        bottom = m1 & m3 & m5 & m7
        inside = m1 & m2 & ~m4 & ~m6
        coll[s:e] = np.any(left | right | bottom, axis=1)
        inner[s:e] = inside.sum(axis=1)
    return coll, inner < empty_thresh, inner


# ----------------------------------------------------------------------------- meshes (ray probes)


def _probe_layout(geom: GripperGeometry):
    """Probe rays in the gripper frame as (kind, a, b): fingers along +x at (y offset, z); palm along +y at (x, z)."""
    h, fw, db = geom.height_m, geom.finger_width_m, geom.depth_base_m
    eps = 1e-4
    zs = (-h / 2 + eps, 0.0, h / 2 - eps)
    finger = []
    for side in (-1.0, 1.0):
        for off in (eps, fw / 2, fw - eps):  # distance outward from the inner finger face
            for z in zs:
                finger.append((side, off, z))
    palm = [(x, z) for x in (-db - eps, -db - fw + eps) for z in zs]
    return finger, palm


def probe_rays(R, t, width, depth, geom: GripperGeometry = DEFAULT_GRIPPER, probes=None):
    """Rays that sample the gripper boxes: ``(rays (G, K, 6) float32 origin + unit direction, lengths (G, K))``.

    Per finger 3 x 3 rays along +x from the back of the palm (x = -(db + fw)) to
    the fingertip (x = depth), at the inner face, middle and outer face of the
    finger and at z = -h/2, 0, +h/2; across the palm 2 x 3 rays along +y at its
    front and back faces. An obstacle thinner than about half a finger can slip
    between the probes; anything larger is caught. ``probes``: indices of a subset (default all 24).
    """
    R, t, w, d = _as_grasp_params(R, t, width, depth)
    finger, palm = _probe_layout(geom)
    if probes is not None:
        nf0 = len(finger)
        sel = [int(k) for k in probes]
        finger, palm = [finger[k] for k in sel if k < nf0], [palm[k - nf0] for k in sel if k >= nf0]
    fw, db = geom.finger_width_m, geom.depth_base_m
    G = len(R)
    nf, npl = len(finger), len(palm)
    K = nf + npl
    f32 = np.float32
    ax, ay, az = R[:, :, 0].astype(f32), R[:, :, 1].astype(f32), R[:, :, 2].astype(f32)
    tt = t.astype(f32)
    hw = (w / 2).astype(f32)
    rays = np.empty((G, K, 6), dtype=f32)
    x0 = -(db + fw)
    side = np.array([s for s, _, _ in finger], dtype=f32)
    off = np.array([o for _, o, _ in finger], dtype=f32)
    zf = np.array([z for _, _, z in finger], dtype=f32)
    ycoef = side[None, :] * (hw[:, None] + off[None, :])                      # (G, nf)
    rays[:, :nf, :3] = (tt + f32(x0) * ax)[:, None, :] + ycoef[:, :, None] * ay[:, None, :] \
        + zf[None, :, None] * az[:, None, :]
    rays[:, :nf, 3:] = ax[:, None, :]
    xp = np.array([x for x, _ in palm], dtype=f32)
    zp = np.array([z for _, z in palm], dtype=f32)
    rays[:, nf:, :3] = tt[:, None, :] + xp[None, :, None] * ax[:, None, :] \
        - (hw + f32(fw))[:, None, None] * ay[:, None, :] + zp[None, :, None] * az[:, None, :]
    rays[:, nf:, 3:] = ay[:, None, :]
    length = np.empty((G, K), dtype=f32)
    length[:, :nf] = (d - x0).astype(f32)[:, None]
    length[:, nf:] = (w + 2 * fw).astype(f32)[:, None]
    return rays, length


def _ray_hits(raycaster, flat: np.ndarray, length: np.ndarray) -> np.ndarray:
    th, nrm = raycaster.cast_rays(flat)
    dots = nrm[:, 0] * flat[:, 3] + nrm[:, 1] * flat[:, 4] + nrm[:, 2] * flat[:, 5]
    return (th <= length) | (np.isfinite(th) & (dots > 0))


#: probes cast first (finger middles and palm faces at z = 0); the rest only for grasps still free
_FIRST_PROBES = (4, 13, 19, 22)


def mesh_collisions(raycaster, R, t, width, depth, geom: GripperGeometry = DEFAULT_GRIPPER,
                    chunk: int = 100_000) -> np.ndarray:
    """(G,) bool: the gripper boxes intersect the (watertight) meshes of ``raycaster``.

    A probe ray collides when it meets a surface within its length, or when its
    first hit is an exit (the probe started inside a solid). Four central probes
    go first; the other probes are cast only for grasps they left collision-free.
    """
    R, t, w, d = _as_grasp_params(R, t, width, depth)
    G = len(R)
    out = np.zeros(G, dtype=bool)
    if G == 0 or raycaster.num_meshes == 0:
        return out
    first = np.asarray(_FIRST_PROBES)
    rest = np.setdiff1d(np.arange(24), first)
    for s in range(0, G, chunk):
        e = min(G, s + chunk)
        rays, L = probe_rays(R[s:e], t[s:e], w[s:e], d[s:e], geom, probes=first)
        coll = _ray_hits(raycaster, rays.reshape(-1, 6), L.reshape(-1)).reshape(-1, len(first)).any(axis=1)
        free = np.flatnonzero(~coll) + s
        if len(free):
            rays, L = probe_rays(R[free], t[free], w[free], d[free], geom, probes=rest)
            h2 = _ray_hits(raycaster, rays.reshape(-1, 6), L.reshape(-1)).reshape(len(free), len(rest))
            coll[free - s] = h2.any(axis=1)
        out[s:e] = coll
    return out


# ----------------------------------------------------------------------------- planes


def box_corners(R, t, width, depth, geom: GripperGeometry = DEFAULT_GRIPPER) -> np.ndarray:
    """(G, 24, 3) corners of the two fingers and the palm."""
    R, t, w, d = _as_grasp_params(R, t, width, depth)
    h, fw, db = geom.height_m, geom.finger_width_m, geom.depth_base_m
    G = len(R)
    boxes = []  # (xlo, xhi, ylo, yhi) per box, arrays of (G,)
    boxes.append((np.full(G, -db), d, -(w / 2 + fw), -w / 2))
    boxes.append((np.full(G, -db), d, w / 2, w / 2 + fw))
    boxes.append((np.full(G, -(db + fw)), np.full(G, -db), -(w / 2 + fw), w / 2 + fw))
    corners = []
    for xlo, xhi, ylo, yhi in boxes:
        for x in (xlo, xhi):
            for y in (ylo, yhi):
                for z in (-h / 2, h / 2):
                    corners.append(np.stack([x, y, np.full(G, z)], axis=1))
    local = np.stack(corners, axis=1)  # (G, 24, 3)
    return np.einsum("gij,gkj->gki", R, local) + t[:, None, :]


def plane_clearance(R, t, width, depth, plane_normal, plane_offset: float,
                    geom: GripperGeometry = DEFAULT_GRIPPER) -> np.ndarray:
    """(G,) signed height (m) of the lowest point of the gripper boxes (fingers, palm) above the
    plane ``n . p = offset`` (n points out of the solid side); negative = below it.

    Per box the lowest corner is ``n . centre - sum_k |n . axis_k| half_k`` (no corner enumeration).
    """
    R, t, w, d = _as_grasp_params(R, t, width, depth)
    h, fw, db = geom.height_m, geom.finger_width_m, geom.depth_base_m
    n = np.asarray(plane_normal, dtype=np.float64)
    n = n / np.linalg.norm(n)
    r = np.einsum("gji,j->gi", R, n)           # the normal in the gripper frame, (G, 3)
    ar = np.abs(r)
    nt = t @ n
    # fingers: x in [-db, d], |y| in [w/2, w/2 + fw]; palm: x in [-db - fw, -db], |y| < w/2 + fw
    fx_c, fx_h = (d - db) / 2, (d + db) / 2
    fy_c = w / 2 + fw / 2
    low_fingers = nt + r[:, 0] * fx_c - ar[:, 0] * fx_h - ar[:, 1] * (fw / 2) - ar[:, 2] * (h / 2)
    low = low_fingers - ar[:, 1] * fy_c      # the lower of the two fingers (centres at y = +-fy_c)
    low_palm = nt + r[:, 0] * (-db - fw / 2) - ar[:, 0] * (fw / 2) - ar[:, 1] * (w / 2 + fw) - ar[:, 2] * (h / 2)
    return np.minimum(low, low_palm) - float(plane_offset)


def plane_collisions(R, t, width, depth, plane_normal, plane_offset: float,
                     geom: GripperGeometry = DEFAULT_GRIPPER, tol_m: float = 1e-4) -> np.ndarray:
    """(G,) bool: some gripper box reaches below the plane ``n . p = offset`` (see :func:`plane_clearance`)."""
    return plane_clearance(R, t, width, depth, plane_normal, plane_offset, geom) < -tol_m
