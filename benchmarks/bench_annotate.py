"""Grasp-label speed probe: grasps evaluated per second per object, and the whole-library projection.

    python benchmarks/bench_annotate.py [--objects 6] [--points 256] [--workers 2] [--json OUT]

Labels a stratified sample of objects (GSS / GDS / large, in name order) with the
annotation settings of the ``default`` dataset preset (``--points`` overrides the
number of labelled points), without the cache, one process, one ray-casting thread,
and prints per object: faces, grasps (points x 300 views x 12 angles x 4 depths),
seconds, grasps/s and the force-closure / valid fractions. The projection for the
whole library is (sum over the library of grasps) / (measured grasps/s) / workers,
against the budget of 30 minutes on 2 cores. Without a built library
(``sim_assets/objects``) it labels stand-in meshes made by the same procedural
family generators (visual-mesh pipeline, no convex decomposition) and says so.
Asserts nothing.
"""

from __future__ import annotations

import argparse
import json
import time

BUDGET_S = 30 * 60


def library_meshes(n: int):
    """[(name, scale_class, mesh)] of a stratified sample and the library size; stand-ins if not built."""
    from sbgrasp.catalogue import load_catalogue
    from sbgrasp.assets.meshes import load_mesh

    cat = load_catalogue(include_user=False)
    if len(cat):
        by_class = {c: cat.select(scale_classes=c) for c in ("GSS", "GDS", "large")}
        picked = _stratified(by_class, n)
        return [(o.name, o.scale_class, load_mesh(o.visual_mesh_path)) for o in picked], len(cat), "library"
    from sbgrasp.assets.build import N_VARIANTS, family_mesh
    from sbgrasp.assets.meshes import centre_on_bbox, limit_faces
    from sbgrasp.assets.families import FAMILIES

    by_class = {c: [f for f in FAMILIES if f.scale_class == c] for c in ("GSS", "GDS", "large")}
    picked = _stratified(by_class, n)
    out = [(f.name, f.scale_class, limit_faces(centre_on_bbox(family_mesh(f, 0)[0]))) for f in picked]
    return out, len(FAMILIES) * (N_VARIANTS + 1), "stand-in (library not built)"


def _stratified(by_class: dict, n: int) -> list:
    order = []
    lists = {c: sorted(v, key=lambda o: o.name) for c, v in by_class.items()}
    idx = {c: 0 for c in lists}
    while len(order) < n and any(idx[c] < len(lists[c]) for c in lists):
        for c in ("GSS", "GDS", "large"):
            if len(order) < n and idx[c] < len(lists[c]):
                # spread through the list rather than taking neighbours
                k = (idx[c] * 7) % len(lists[c])
                item = lists[c][k]
                if item not in order:
                    order.append(item)
                idx[c] += 1
    return order


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--objects", type=int, default=6)
    ap.add_argument("--points", type=int, default=None, help="labelled points per object (default: the preset's)")
    ap.add_argument("--workers", type=int, default=2, help="processes assumed for the projection")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)

    from sbgrasp.data.annotate import annotate_mesh
    from sbgrasp.data.presets import preset

    cfg = preset("default").annotation
    if args.points:
        from dataclasses import replace

        cfg = replace(cfg, num_points=int(args.points))
    import open3d  # noqa: F401  (import cost outside the timings)

    meshes, library_size, source = library_meshes(args.objects)
    print(f"annotation: {cfg.num_points} points x {cfg.num_views} views x {cfg.num_angles} angles x "
          f"{len(cfg.depths_m)} depths = {cfg.grasps_per_object:,} grasps per object; meshes: {source}")
    print(f"{'object':<28} {'class':<6} {'faces':>6} {'seconds':>8} {'grasps/s':>10} {'fc':>6} {'valid':>6}")
    rows = []
    for name, cls, mesh in meshes:
        t0 = time.perf_counter()
        lab = annotate_mesh(mesh, cfg)
        dt = time.perf_counter() - t0
        n = lab.meta["num_grasps"]
        rows.append({"name": name, "scale_class": cls, "faces": int(len(mesh.faces)), "seconds": dt,
                     "grasps": n, "grasps_per_s": n / dt, "fraction_force_closure": lab.meta["fraction_force_closure"],
                     "fraction_valid": lab.meta["fraction_valid"]})
        r = rows[-1]
        print(f"{name:<28} {cls:<6} {r['faces']:>6} {dt:8.2f} {r['grasps_per_s']:10,.0f} "
              f"{r['fraction_force_closure']:6.3f} {r['fraction_valid']:6.3f}")
    total_grasps = sum(r["grasps"] for r in rows)
    total_s = sum(r["seconds"] for r in rows)
    rate = total_grasps / total_s
    lib_grasps = library_size * cfg.grasps_per_object
    one = lib_grasps / rate
    proj = one / max(1, args.workers)
    print(f"\nmean: {rate:,.0f} grasps/s per process ({total_s / len(rows):.1f} s per object)")
    print(f"library: {library_size} objects, {lib_grasps:,} grasps -> {one / 60:.1f} min in one process, "
          f"{proj / 60:.1f} min with {args.workers} workers (budget {BUDGET_S / 60:.0f} min on 2 cores: "
          f"{'within' if proj <= BUDGET_S else 'OVER'})")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"config": cfg.to_dict(), "source": source, "objects": rows, "grasps_per_s": rate,
                       "library_objects": library_size, "projected_s_one_process": one,
                       "projected_s": proj, "workers": args.workers}, fh, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
