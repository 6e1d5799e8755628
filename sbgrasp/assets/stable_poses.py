"""An object's resting poses on a plane: trimesh's quasi-static estimate, merged into classes.

:func:`pose_candidates` gives the classes (most probable first); the build checks each in
PyBullet (:mod:`sbgrasp.assets.pose_check`) and :func:`finalize_poses` keeps the ones that
held, padding rotationally symmetric objects with yaw copies.
"""

from __future__ import annotations

import numpy as np

STABLE_POSE_SETTINGS: dict = {
    "max_poses": 5,
    "min_distinct": 3,
    "min_probability": 0.01,
    "merge_angle_deg": 15.0,
    "support": "convex hull of the collision hulls",
    "sim_check": "each pose held 0.5 s in PyBullet (default PhysicsConfig), kept if it tilts < 5 deg",
}


def quat_xyzw(R: np.ndarray) -> list[float]:
    """The rotation matrix ``R`` as a unit quaternion (x, y, z, w) with w >= 0."""
    from scipy.spatial.transform import Rotation

    q = Rotation.from_matrix(R).as_quat()
    if q[3] < 0:
        q = -q
    return [float(x) for x in q]


def pose_candidates(support, com: np.ndarray, settings: dict | None = None) -> list[dict]:
    """Resting-pose classes of a solid whose contact geometry is ``support`` (most probable first).

    ``support``: mesh whose convex hull touches the plane (the collision
    hulls' vertices, so the poses are those of the simulated body). trimesh's
    quasi-static estimate gives one pose per hull face; poses are merged
    into classes when their up-direction (object frame) is within
    ``merge_angle_deg`` or when they share height and probability (a symmetry
    class, e.g. the side faces of a cylinder or the faces of a sphere).
    Returns dicts with ``R`` (object -> world rotation), ``z``, ``p``.
    """
    import trimesh

    s = dict(STABLE_POSE_SETTINGS, **(settings or {}))
    with np.errstate(all="ignore"):
        transforms, probs = trimesh.poses.compute_stable_poses(support, center_mass=np.asarray(com))
    verts = np.asarray(support.convex_hull.vertices)
    cands = []
    for T, p in zip(transforms, probs):
        R = np.asarray(T)[:3, :3]
        z = float(-np.min((verts @ R.T)[:, 2]))
        up_obj = R.T @ np.array([0.0, 0.0, 1.0])
        cands.append({"R": R, "z": z, "p": float(p), "up": up_obj})
    cands.sort(key=lambda c: -c["p"])
    cos_t = np.cos(np.radians(s["merge_angle_deg"]))
    classes: list[dict] = []
    for c in cands:
        for k in classes:
            same_up = float(np.dot(k["up"], c["up"])) > cos_t
            same_sym = abs(k["z"] - c["z"]) < 5e-4 and abs(k["p0"] - c["p"]) <= 0.03 * max(k["p0"], c["p"]) + 1e-6
            if same_up or same_sym:
                k["p"] += c["p"]
                break
        else:
            classes.append(dict(c, p0=c["p"]))
    total = sum(k["p"] for k in classes) or 1.0
    for k in classes:
        k["p"] /= total
    classes.sort(key=lambda k: -k["p"])
    return classes


def finalize_poses(classes: list[dict], settings: dict | None = None) -> list[dict]:
    """Keep the most probable (>= ``min_probability``) classes; pad with yaw copies up to ``min_distinct``.

    Padding happens only when the object genuinely has fewer distinct poses
    (a ball, a bowl): yaw-rotated copies of the most probable pose share its
    probability.
    """
    s = dict(STABLE_POSE_SETTINGS, **(settings or {}))
    keep = [k for k in classes if k["p"] >= s["min_probability"]] or classes[:1]
    keep = keep[: s["max_poses"]]
    out = [{"quat_xyzw": quat_xyzw(k["R"]), "z_m": k["z"], "probability": k["p"]} for k in keep]
    if len(out) < s["min_distinct"] and out:
        base = keep[0]
        n_copies = s["min_distinct"] - len(out) + 1
        share = base["p"] / n_copies
        out[0]["probability"] = share
        for i in range(1, n_copies):
            a = 2 * np.pi * i / n_copies
            Rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
            out.append({"quat_xyzw": quat_xyzw(Rz @ base["R"]), "z_m": base["z"], "probability": share, "yaw_copy": True})
        out.sort(key=lambda d: -d["probability"])
    for d in out:
        d["quat_xyzw"] = [round(x, 8) for x in d["quat_xyzw"]]
        d["z_m"] = round(d["z_m"], 7)
        d["probability"] = round(d["probability"], 6)
    return out


def stable_poses(support, com: np.ndarray, settings: dict | None = None) -> list[dict]:
    """Distinct resting poses (no physics check): :func:`pose_candidates` + :func:`finalize_poses`."""
    return finalize_poses(pose_candidates(support, com, settings), settings)
