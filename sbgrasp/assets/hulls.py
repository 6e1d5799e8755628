"""Collision geometry: an object's convex hulls (CoACD, hull bisection, pre-cut pieces).

:func:`convex_decomposition` is the entry point: CoACD on the whole mesh (crash-safe, in a
child process: :mod:`sbgrasp.assets.coacd_server`, with :func:`bisect_hulls` as the
fallback), or, for families with a pre-cut plan (:func:`precut_pieces`: angular sectors
and z bands, or a grid), one hull per tight piece and bisection for the others.
"""

from __future__ import annotations

import numpy as np

from sbgrasp.assets.coacd_server import CoacdCrash, run_coacd
from sbgrasp.assets.meshes import MeshError, trimesh_to_manifold

#: CoACD settings chosen for speed (a whole-library build must fit ~15 min on one core).
COACD_SETTINGS: dict = {
    "threshold": 0.05,
    "max_convex_hull": 24,
    "preprocess_mode": "auto",  # procedural meshes are manifold: no remeshing, thin parts stay thin
    "preprocess_resolution": 40,
    "resolution": 1000,
    "mcts_nodes": 15,
    "mcts_iterations": 60,
    "mcts_max_depth": 2,
    "pca": False,
    "merge": True,
    "decimate": True,
    "max_ch_vertex": 96,
    "seed": 0,
}

#: a mesh whose convex hull is this close to its volume gets its hull as the single collision part
SINGLE_HULL_RATIO = 1.025
SINGLE_HULL_MAX_VERTICES = 160
#: a pre-cut piece whose hull is within this ratio of its volume is taken as one hull ...
PIECE_DIRECT_RATIO = 1.3
#: ... otherwise it is bisected until every part's hull is within this ratio
PIECE_BISECT_RATIO = 1.2


def convex_hull(vertices):
    """``(vertices, faces, volume)`` of the convex hull of a point set."""
    import trimesh

    h = trimesh.Trimesh(np.asarray(vertices, dtype=np.float64), process=False).convex_hull
    return np.asarray(h.vertices), np.asarray(h.faces), float(h.volume)


def decimate_hull(v: np.ndarray, max_vertices: int) -> np.ndarray:
    """Keep at most ``max_vertices`` hull vertices (farthest-point sampling; deterministic)."""
    if len(v) <= max_vertices:
        return v
    c = v.mean(axis=0)
    idx = [int(np.argmax(np.linalg.norm(v - c, axis=1)))]
    d = np.linalg.norm(v - v[idx[0]], axis=1)
    for _ in range(max_vertices - 1):
        i = int(np.argmax(d))
        idx.append(i)
        d = np.minimum(d, np.linalg.norm(v - v[i], axis=1))
    return v[sorted(idx)]


def bisect_hulls(tm, max_ratio: float = 1.08, depth: int = 5, max_vertices: int = 64):
    """Fallback decomposition: split along the longest axis until each piece's hull is tight."""
    out = []
    stack = [(trimesh_to_manifold(tm), 0)]
    while stack:
        piece, d = stack.pop()
        vol = piece.volume()
        if piece.is_empty() or vol <= 0:
            continue
        pts = np.asarray(piece.to_mesh().vert_properties, dtype=np.float64)[:, :3]
        hv, hf, hvol = convex_hull(pts)
        if d >= depth or hvol <= max_ratio * vol:
            hv, hf, _ = convex_hull(decimate_hull(hv, max_vertices))
            out.append((hv, hf))
            continue
        b = piece.bounding_box()
        lo, hi = np.asarray(b[:3]), np.asarray(b[3:])
        ax = int(np.argmax(hi - lo))
        n = [0.0, 0.0, 0.0]
        n[ax] = 1.0
        above, below = piece.split_by_plane(n, float((lo[ax] + hi[ax]) / 2))
        for part in (above, below):
            for q in part.decompose():
                stack.append((q, d + 1))
    return out


def convex_decomposition(tm, settings: dict, pieces=None, direct_ratio: float = PIECE_DIRECT_RATIO) -> tuple[list, dict]:
    """Convex hulls approximating ``tm``, sorted deterministically, and a report.

    Without ``pieces``: CoACD on the whole mesh (in a child process; if it
    aborts it is retried with another seed, then :func:`bisect_hulls` is used).
    With ``pieces`` (pre-cut parts of ``tm``, same frame): a piece whose
    convex hull is within ``direct_ratio`` of its volume is its own hull; the
    others are split by :func:`bisect_hulls` (deterministic and fast; CoACD is
    slow and erratic on such small pieces).
    """
    kw = dict(settings)
    max_v = int(kw.get("max_ch_vertex", 256))
    hulls = []
    report = {"pieces": len(pieces) if pieces else 1, "direct_hulls": 0, "bisected_pieces": 0, "coacd_calls": 0,
              "fallbacks": []}
    if pieces:
        for piece in pieces:
            hv, hf, hvol = convex_hull(piece.vertices)
            if hvol <= direct_ratio * float(piece.volume):
                hv, hf, _ = convex_hull(decimate_hull(hv, max_v))
                hulls.append((hv, hf))
                report["direct_hulls"] += 1
            else:
                hulls.extend(bisect_hulls(piece, max_ratio=PIECE_BISECT_RATIO, depth=4, max_vertices=max_v))
                report["bisected_pieces"] += 1
    else:
        parts = None
        for attempt in range(2):
            try:
                report["coacd_calls"] += 1
                parts = run_coacd(tm, dict(kw, seed=int(kw.get("seed", 0)) + attempt))
                break
            except CoacdCrash as exc:
                report["fallbacks"].append(f"attempt {attempt}: {exc}")
        if parts is None:
            report["fallbacks"].append("bisection fallback")
            hulls.extend(bisect_hulls(tm, max_vertices=max_v))
        else:
            for v, _f in parts:
                if len(v) < 4:
                    continue
                try:
                    hv, hf, hvol = convex_hull(v)
                except Exception:
                    continue
                if hvol > 0:
                    hulls.append((hv, hf))
    if not hulls:
        raise MeshError("convex decomposition returned no usable hull")
    hulls.sort(key=lambda vf: tuple(np.round(vf[0].mean(axis=0), 6)) + (len(vf[0]),))
    return hulls, report


def hulls_union_volume(hulls) -> float:
    import manifold3d as mf

    ms = [mf.Manifold.hull_points(np.asarray(v, dtype=np.float64)) for v, _ in hulls]
    return float(mf.Manifold.batch_boolean(ms, mf.OpType.Add).volume())


def _hull_ratio(q) -> float:
    import manifold3d as mf

    pts = np.asarray(q.to_mesh().vert_properties, dtype=np.float64)[:, :3]
    return mf.Manifold.hull_points(pts).volume() / max(q.volume(), 1e-12)


def _merge_runs(pieces, merge_ratio: float):
    """Merge consecutive pieces while the merged piece is connected and its hull stays tight."""
    out, run = [], None
    for piece in pieces:
        if run is not None:
            merged = run + piece
            if len(merged.decompose()) == 1 and _hull_ratio(merged) <= merge_ratio:
                run = merged
                continue
            out.extend(q for q in run.decompose() if q.volume() > 1e-9)
        run = piece
    if run is not None:
        out.extend(q for q in run.decompose() if q.volume() > 1e-9)
    return out


def sector_pieces(m, sectors: int, z_levels=(), merge_ratio: float = 1.03):
    """Cut a manifold (axis of revolution = z through the origin) into angular sectors and z bands.

    Within each band, neighbouring sectors are merged while the convex hull
    of the merged piece stays within ``merge_ratio`` of its volume (a flat
    floor becomes one piece; a curved wall stays one piece per sector).
    """
    import manifold3d as mf

    from sbgrasp.assets.families import poly

    bb = m.bounding_box()
    rbig = 10.0 * max(abs(x) for x in bb) + 1.0
    zs = [bb[2] - 1.0] + sorted(z_levels) + [bb[5] + 1.0]
    out = []
    for z0, z1 in zip(zs[:-1], zs[1:]):
        band = m ^ mf.Manifold.cube([2 * rbig, 2 * rbig, z1 - z0]).translate([-rbig, -rbig, z0])
        if band.is_empty():
            continue
        row = []
        for k in range(sectors):
            a0, a1 = 2 * np.pi * k / sectors, 2 * np.pi * (k + 1) / sectors
            pts = [(0.0, 0.0)] + [(rbig * np.cos(a), rbig * np.sin(a)) for a in np.linspace(a0, a1, 4)]
            piece = band ^ poly(pts).extrude(z1 - z0 + 2.0).translate([0, 0, z0 - 1.0])
            if not piece.is_empty() and piece.volume() > 1e-9:
                row.append(piece)
        out.extend(_merge_runs(row, merge_ratio))
    return out


def grid_pieces(m, cell: float, merge_ratio: float = 1.05):
    """Cut a manifold by a grid of axis-aligned planes about ``cell`` apart (thin plates, rings, slots).

    Consecutive cells along the last cut axis are merged back while their hull stays tight.
    """
    bb = m.bounding_box()
    pieces = [m]
    for ax in range(3):
        ext = bb[ax + 3] - bb[ax]
        k = int(round(ext / cell))
        if k < 2:
            continue
        cuts = np.linspace(bb[ax], bb[ax + 3], k + 1)[1:-1]
        n = [0.0, 0.0, 0.0]
        n[ax] = 1.0
        new = []
        for p in pieces:
            rest = p
            for c in cuts:
                upper, lower = rest.split_by_plane(n, float(c))
                new.extend(q for q in lower.decompose() if q.volume() > 1e-9)
                rest = upper
                if rest.is_empty():
                    break
            new.extend(q for q in rest.decompose() if q.volume() > 1e-9)
        pieces = new
    return _merge_runs(pieces, merge_ratio)


def precut_pieces(m, plan: dict):
    """Pieces of ``m`` (mm) for a pre-cut plan: ``sectors`` (+ ``z_mm``) or ``grid_mm``."""
    if "sectors" in plan:
        return sector_pieces(m, int(plan["sectors"]), plan.get("z_mm", ()))
    if "grid_mm" in plan:
        return grid_pieces(m, float(plan["grid_mm"]))
    raise ValueError(f"unknown pre-cut plan {plan}")
