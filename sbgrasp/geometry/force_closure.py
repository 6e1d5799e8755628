"""Jaw contacts by ray casting and the antipodal (force-closure) test.

Contacts follow dex-net's ``close_fingers`` as graspnetAPI uses it: the two jaws
start at ``centre -/+ (width / 2) * closing_axis`` and move towards each other
along the closing axis; each stops at the first surface it meets (a ray of
length ``width``). The antipodal test of dex-net's ``force_closure``: at each
contact the angle between the inward surface normal and the line to the other
contact must be at most ``arctan(mu)``. The smallest passing ``mu`` is
``tan(max(angle_1, angle_2))``; a contact whose inward normal points away from
the other contact (a jaw that started inside the object) never passes.

All arrays are float64 in one frame (the mesh's); normals are outward unit
normals of the hit triangles.
"""

from __future__ import annotations

import numpy as np

#: friction coefficients the labels use (issue 5): 0.1, 0.2, ..., 1.0
LABEL_MU_GRID = tuple(round(0.1 * k, 1) for k in range(1, 11))
#: friction coefficients the AP evaluation uses (graspnetAPI): 0.2, 0.4, ..., 1.2
EVAL_MU_GRID = (0.2, 0.4, 0.6, 0.8, 1.0, 1.2)


class MeshRaycaster:
    """An Open3D ``RaycastingScene`` around one or more triangle meshes (vertices in metres).

    ``cast(origins, directions)`` returns ``(t_hit, normals, geometry_ids)``: the
    distance to the first hit (``inf`` for none; directions must be unit vectors),
    the outward unit normal of the hit triangle, and which added mesh was hit
    (-1 for none). ``nthreads=0`` lets Open3D choose.
    """

    def __init__(self, meshes=(), nthreads: int = 0):
        from sbgrasp.core.open3d_import import load_open3d

        o3d = load_open3d()  # heavy; only here
        self._o3d = o3d
        self.scene = o3d.t.geometry.RaycastingScene()
        self.nthreads = int(nthreads)
        self.num_meshes = 0
        for vertices, faces in meshes:
            self.add(vertices, faces)

    @classmethod
    def from_trimesh(cls, mesh, nthreads: int = 0) -> "MeshRaycaster":
        return cls([(mesh.vertices, mesh.faces)], nthreads=nthreads)

    def add(self, vertices, faces) -> int:
        o3d = self._o3d
        v = o3d.core.Tensor(np.ascontiguousarray(vertices, dtype=np.float32))
        f = o3d.core.Tensor(np.ascontiguousarray(faces, dtype=np.uint32))
        gid = int(self.scene.add_triangles(v, f))
        self.num_meshes += 1
        return gid

    def cast(self, origins: np.ndarray, directions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        o = np.asarray(origins, dtype=np.float32).reshape(-1, 3)
        d = np.asarray(directions, dtype=np.float32).reshape(-1, 3)
        t, normals, gid = self.cast_rays(np.concatenate([o, d], axis=1), with_ids=True)
        return t.astype(np.float64), normals.astype(np.float64), gid

    def cast_rays(self, rays: np.ndarray, with_ids: bool = False):
        """Fast path: ``rays`` (N, 6) float32 (origin, unit direction) -> ``(t_hit, normals[, ids])`` float32."""
        rays = np.ascontiguousarray(rays, dtype=np.float32).reshape(-1, 6)
        n = len(rays)
        if n == 0 or self.num_meshes == 0:
            out = (np.full(n, np.inf, dtype=np.float32), np.zeros((n, 3), dtype=np.float32))
            return out + (np.full(n, -1, dtype=np.int64),) if with_ids else out
        res = self.scene.cast_rays(self._o3d.core.Tensor(rays), nthreads=self.nthreads)
        t = res["t_hit"].numpy()
        normals = res["primitive_normals"].numpy()
        if not with_ids:
            return t, normals
        gid = res["geometry_ids"].numpy().astype(np.int64)
        gid[~np.isfinite(t)] = -1
        gid[gid > 1 << 30] = -1  # INVALID_ID
        return t, normals, gid

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Unsigned distance (m) from each point to the nearest surface."""
        p = np.asarray(points, dtype=np.float32).reshape(-1, 3)
        if len(p) == 0 or self.num_meshes == 0:
            return np.full(len(p), np.inf)
        d = self.scene.compute_distance(self._o3d.core.Tensor(p), nthreads=self.nthreads)
        return d.numpy().astype(np.float64)


def find_contacts(raycaster: MeshRaycaster, centres: np.ndarray, closing_axes: np.ndarray,
                  widths: np.ndarray) -> dict:
    """Close two jaws along ``closing_axes`` onto the mesh.

    centres (N, 3): midpoint between the jaws (for graspnet grasps the point at
    x = depth of the gripper frame); closing_axes (N, 3) unit; widths (N,) opening.
    Returns a dict of arrays: ``found`` (N,) both jaws meet the surface from outside within the opening,
    ``c1``/``c2`` contacts of the jaw starting at ``-axis`` / ``+axis``,
    ``n1``/``n2`` their outward normals, ``t1``/``t2`` travel distances, and
    ``contact_width`` = ``width - t1 - t2`` (distance between the contacts along the axis).
    """
    c = np.asarray(centres, dtype=np.float64).reshape(-1, 3)
    y = np.asarray(closing_axes, dtype=np.float64).reshape(-1, 3)
    n = len(c)
    w = np.broadcast_to(np.asarray(widths, dtype=np.float64), (n,))
    start1 = c - 0.5 * w[:, None] * y   # jaw 1 moves along +y
    start2 = c + 0.5 * w[:, None] * y   # jaw 2 moves along -y
    rays = np.empty((2 * n, 6), dtype=np.float32)
    rays[:n, :3], rays[:n, 3:] = start1, y
    rays[n:, :3], rays[n:, 3:] = start2, -y
    t, nrm = raycaster.cast_rays(rays)
    t = t.astype(np.float64)
    nrm = nrm.astype(np.float64)
    t1, t2 = t[:n], t[n:]
    # a jaw must meet the surface from outside (entering: normal against the motion); a jaw that
    # starts inside the solid only finds an exit and has no contact
    enter1 = np.einsum("ij,ij->i", nrm[:n], y) < 0
    enter2 = np.einsum("ij,ij->i", nrm[n:], -y) < 0
    found = np.isfinite(t1) & np.isfinite(t2) & (t1 <= w) & (t2 <= w) & enter1 & enter2
    return {
        "found": found,
        "c1": start1 + np.where(np.isfinite(t1), t1, 0.0)[:, None] * y,
        "c2": start2 - np.where(np.isfinite(t2), t2, 0.0)[:, None] * y,
        "n1": nrm[:n],
        "n2": nrm[n:],
        "t1": t1,
        "t2": t2,
        "contact_width": w - np.where(np.isfinite(t1), t1, w) - np.where(np.isfinite(t2), t2, w),
    }


def antipodal_min_mu(c1: np.ndarray, n1: np.ndarray, c2: np.ndarray, n2: np.ndarray) -> np.ndarray:
    """Smallest friction coefficient for which the contact pair is in force closure (dex-net test).

    c1, c2 (N, 3) contacts; n1, n2 (N, 3) *outward* surface normals there.
    Returns (N,) ``tan(max(alpha_1, alpha_2))`` with alpha_i the angle between the
    inward normal at contact i and the line to the other contact; ``inf`` when a
    normal points away from the other contact or the contacts coincide.
    """
    c1 = np.asarray(c1, dtype=np.float64).reshape(-1, 3)
    c2 = np.asarray(c2, dtype=np.float64).reshape(-1, 3)
    n1 = np.asarray(n1, dtype=np.float64).reshape(-1, 3)
    n2 = np.asarray(n2, dtype=np.float64).reshape(-1, 3)
    diff = c2 - c1
    dist = np.linalg.norm(diff, axis=1)
    ok = dist > 1e-9
    u = diff / np.where(ok, dist, 1.0)[:, None]
    l1 = np.linalg.norm(n1, axis=1)
    l2 = np.linalg.norm(n2, axis=1)
    ok &= (l1 > 1e-9) & (l2 > 1e-9)
    cos1 = np.einsum("ij,ij->i", -n1, u) / np.where(l1 > 0, l1, 1.0)      # inward normal at 1 vs 1->2
    cos2 = np.einsum("ij,ij->i", -n2, -u) / np.where(l2 > 0, l2, 1.0)     # inward normal at 2 vs 2->1
    cos = np.minimum(cos1, cos2)
    ok &= cos > 0.0
    ang = np.arccos(np.clip(cos, -1.0, 1.0))
    with np.errstate(over="ignore"):
        mu = np.tan(ang)
    return np.where(ok, mu, np.inf)


def force_closure(c1, n1, c2, n2, mu: float) -> np.ndarray:
    """(N,) bool: the antipodal test passes at friction ``mu`` (angles <= arctan(mu))."""
    return antipodal_min_mu(c1, n1, c2, n2) <= float(mu) * (1.0 + 1e-9) + 1e-12


def smallest_passing_mu(min_mu: np.ndarray, grid=LABEL_MU_GRID) -> np.ndarray:
    """Map minimal friction coefficients to the smallest grid value that passes (``nan`` = none passes)."""
    g = np.asarray(sorted(grid), dtype=np.float64)
    m = np.asarray(min_mu, dtype=np.float64)
    idx = np.searchsorted(g * (1.0 + 1e-9) + 1e-12, m, side="left")
    out = np.full(m.shape, np.nan)
    ok = idx < len(g)
    out[ok] = g[idx[ok]]
    return out


def mu_code(min_mu: np.ndarray, grid=LABEL_MU_GRID) -> np.ndarray:
    """uint8 index into ``grid`` + 1 of the smallest passing mu, 0 when none passes (label storage)."""
    g = np.asarray(sorted(grid), dtype=np.float64)
    m = np.asarray(min_mu, dtype=np.float64)
    idx = np.searchsorted(g * (1.0 + 1e-9) + 1e-12, m, side="left")
    return np.where(idx < len(g), idx + 1, 0).astype(np.uint8)
