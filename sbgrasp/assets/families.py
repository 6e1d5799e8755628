"""Procedural YCB-like object families (geometry only, millimetres, manifold3d solids).

Every family is a :class:`Family`: a YCB counterpart, a scale class, the real
object's size and mass (bounding box and mass of the YCB object set as published
with it: Calli et al., "The YCB Object and Model Set", ICAR 2015), a colour, default
shape parameters and a variant sampler. ``Family.make(params)`` returns a
``manifold3d.Manifold`` in millimetres; :mod:`sbgrasp.assets.build` scales it
to metres, centres it on its bounding box and derives everything else.

Shapes are built from manifold3d primitives (cylinders, spheres, hulls,
extruded / revolved cross-sections) combined with manifold booleans, so every
mesh is an oriented 2-manifold (watertight) by construction.

Importing this module imports manifold3d and numpy (both cheap); it is only
used by the build, never by the catalogue.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, field
from typing import Callable

import manifold3d as mf
import numpy as np

Manifold = mf.Manifold
CS = mf.CrossSection

GENERATOR_VERSION = "1.0.0"

# --------------------------------------------------------------------------- geometry kit (mm)


def box(sx, sy, sz, c=(0.0, 0.0, 0.0)) -> Manifold:
    return Manifold.cube([sx, sy, sz], True).translate(list(c))


def _axis_rot(axis: str):
    return {"z": [0, 0, 0], "x": [0, 90, 0], "y": [-90, 0, 0]}[axis]


def cyl(r, h, c=(0.0, 0.0, 0.0), axis="z", r2=None, n=32) -> Manifold:
    """Cylinder (or frustum with top radius ``r2``) of height ``h`` centred on ``c`` along ``axis``."""
    m = Manifold.cylinder(h, r, -1.0 if r2 is None else r2, n, True)
    return m.rotate(_axis_rot(axis)).translate(list(c))


def sph(r, c=(0.0, 0.0, 0.0), n=24) -> Manifold:
    return Manifold.sphere(r, n).translate(list(c))


def ellipsoid(a, b, c_, c=(0.0, 0.0, 0.0), n=32) -> Manifold:
    return Manifold.sphere(1.0, n).scale([a, b, c_]).translate(list(c))


def rbox(sx, sy, sz, r, c=(0.0, 0.0, 0.0), n=12) -> Manifold:
    """Box with all edges rounded by radius ``r`` (hull of eight corner spheres)."""
    r = float(min(r, sx / 2 - 1e-3, sy / 2 - 1e-3, sz / 2 - 1e-3))
    s = Manifold.sphere(r, n)
    dx, dy, dz = sx / 2 - r, sy / 2 - r, sz / 2 - r
    corners = [s.translate([i * dx, j * dy, k * dz]) for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)]
    return Manifold.batch_hull(corners).translate(list(c))


def capsule(p0, p1, r, n=16) -> Manifold:
    return Manifold.batch_hull([sph(r, p0, n), sph(r, p1, n)])


def union(*parts) -> Manifold:
    flat = []
    for p in parts:
        if isinstance(p, (list, tuple)):
            flat.extend(p)
        else:
            flat.append(p)
    return Manifold.batch_boolean(flat, mf.OpType.Add)


# 2-D helpers ---------------------------------------------------------------


def poly(pts) -> CS:
    """Cross-section from a simple polygon (either winding)."""
    a = np.asarray(pts, dtype=np.float64)
    x, y = a[:, 0], a[:, 1]
    if 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y) < 0:
        a = a[::-1]
    return CS([a])


def circ(r, c=(0.0, 0.0), n=32) -> CS:
    return CS.circle(r, n).translate(list(c))


def rect(x0, y0, x1, y1) -> CS:
    return CS.square([x1 - x0, y1 - y0]).translate([x0, y0])


def stroke(points, r, n=16) -> CS:
    """Thick polyline: union of the hulls of consecutive end circles."""
    pts = [tuple(p) for p in points]
    segs = [CS.batch_hull([circ(r, a, n), circ(r, b, n)]) for a, b in zip(pts[:-1], pts[1:])]
    return CS.batch_boolean(segs, mf.OpType.Add)


def cs_union(*parts) -> CS:
    return CS.batch_boolean(list(parts), mf.OpType.Add)


def extrude(cs: CS, h, z0=None) -> Manifold:
    """Extrude along +z; centred on z=0 unless ``z0`` (bottom) is given."""
    m = cs.extrude(h)
    return m.translate([0, 0, -h / 2 if z0 is None else z0])


def extrude_xz(cs: CS, h, y0=None) -> Manifold:
    """Extrude a profile drawn in the (x, z) plane along y (centred on y=0 unless ``y0``)."""
    m = cs.extrude(h).rotate([90, 0, 0])  # (u, v, w) -> (u, -w, v)
    return m.translate([0, h / 2 if y0 is None else y0 + h, 0])


def revolve(profile, n=40, degrees=360.0) -> Manifold:
    """Revolve an (r, z) profile polygon about the z axis."""
    return poly(profile).revolve(n, degrees)


def vessel(outer_rz, wall, n=48, rim_round=0.8) -> Manifold:
    """Hollow, open-topped solid of revolution with wall thickness ``wall``.

    ``outer_rz``: outer silhouette (r, z) from the bottom centre (r=0, z=0) up
    to the rim (last point), r >= 0. The cavity is the silhouette inset by
    ``wall``; its top lid is cut away, leaving an open rim.
    """
    pr = np.asarray(outer_rz, dtype=np.float64)
    top = pr[-1, 1]
    full = np.concatenate([pr, [[0.0, top]]])
    mirror = full[::-1].copy()
    mirror[:, 0] *= -1
    sil = poly(np.concatenate([full, mirror[1:-1]]))
    inner = sil.offset(-wall, mf.JoinType.Round, 2.0, 24)
    r_top = pr[-1, 0]
    opening = rect(-(r_top - wall), top - wall - 0.01, r_top - wall, top + 1.0)
    cavity = cs_union(inner, opening)
    shell = sil - cavity
    if rim_round > 0:
        shell = shell.offset(-rim_round, mf.JoinType.Round, 2.0, 12).offset(rim_round, mf.JoinType.Round, 2.0, 12)
    half = shell ^ rect(0.0, -1.0, r_top + 10 * wall + 1000.0, top + 1.0)
    return half.revolve(n)


def bend_x(m: Manifold, radius, refine_mm=4.0) -> Manifold:
    """Bend a solid lying along x into an arc in the x-z plane (centre of curvature above)."""
    m = m.refine_to_length(refine_mm)

    def f(v):
        v = np.array(v, dtype=np.float64, copy=True)
        th = v[:, 0] / radius
        rr = radius - v[:, 2]
        out = v.copy()
        out[:, 0] = rr * np.sin(th)
        out[:, 2] = radius - rr * np.cos(th)
        return out

    return m.warp_batch(f)


def lift_x(m: Manifold, fn: Callable[[np.ndarray], np.ndarray], refine_mm=4.0) -> Manifold:
    """Warp z by ``fn(x)`` (a smooth bend of a flat part)."""
    m = m.refine_to_length(refine_mm)

    def f(v):
        v = np.array(v, dtype=np.float64, copy=True)
        v[:, 2] = v[:, 2] + fn(v[:, 0])
        return v

    return m.warp_batch(f)


# --------------------------------------------------------------------------- family record


@dataclass(frozen=True)
class Family:
    """One procedural object family.

    name: canonical object name; ycb_name: the YCB counterpart; scale_class:
    ``GSS`` / ``GDS`` / ``large``; bbox_mm: real object's box (spec, any order);
    mass_g: real object's mass (the canonical object gets exactly this mass;
    variants keep the canonical density); rgba: display colour; friction:
    lateral friction; defaults: shape parameters; ranges: variant parameter
    ranges (``(lo, hi)`` uniform or a list to choose from); size_range: range of
    the variants' overall scale factor; coacd: per-family CoACD overrides;
    precut: a static pre-cut plan ``{"grid_mm": cell}`` for thin plates with
    holes and slots (cut into grid cells before the decomposition);
    hollow solids of revolution (axis = z through the origin) return a
    pre-cut plan with their solid (see :meth:`make_with_precut`): angular
    sectors aligned with the revolution facets and height bands at the
    profile vertices, so each piece of a thin wall is (nearly) convex and the
    collision shape keeps the wall's thickness.
    """

    name: str
    ycb_name: str
    scale_class: str
    bbox_mm: tuple[float, float, float]
    mass_g: float
    rgba: tuple[float, float, float, float]
    builder: Callable[[dict], Manifold]
    defaults: dict = field(default_factory=dict)
    ranges: dict = field(default_factory=dict)
    size_range: tuple[float, float] = (0.85, 1.15)
    friction: float = 0.8
    coacd: dict = field(default_factory=dict)
    precut: dict = field(default_factory=dict)

    def params(self, variant: int, seed: int) -> dict:
        """Shape parameters of variant ``variant`` (0 = canonical: defaults, scale 1)."""
        p = dict(self.defaults)
        p["scale"] = 1.0
        if variant == 0:
            return p
        rng = np.random.default_rng([seed, _stable_int(self.name), variant])
        p["scale"] = float(rng.uniform(*self.size_range))
        for key in sorted(self.ranges):
            spec = self.ranges[key]
            if isinstance(spec, list):
                p[key] = spec[int(rng.integers(len(spec)))]
            else:
                p[key] = float(rng.uniform(*spec))
        return p

    def make(self, params: dict) -> Manifold:
        return self.make_with_precut(params)[0]

    def make_with_precut(self, params: dict) -> tuple[Manifold, dict]:
        """The solid (mm) and its pre-cut plan ``{"sectors": n, "z_mm": [...]}`` (empty dict: none).

        A builder may return ``(manifold, plan)``; the plan's heights are scaled with the solid.
        """
        out = self.builder(params)
        m, plan = (out if isinstance(out, tuple) else (out, {}))
        s = float(params.get("scale", 1.0))
        if s != 1.0:
            m = m.scale([s, s, s])
            if plan:
                plan = dict(plan, z_mm=[z * s for z in plan.get("z_mm", [])])
        return m, dict(plan)


def _stable_int(text: str) -> int:
    return int.from_bytes(hashlib.sha256(text.encode()).digest()[:4], "little")


# --------------------------------------------------------------------------- GSS builders


def make_fork(p) -> Manifold:
    L, W, t, H = 198.0, 27.0 * p["width"], 3.2, 16.0
    nt = int(p["tines"])
    tine_len = 38.0 * p["tine_len"]
    head0 = L - tine_len - 20.0
    handle = CS.batch_hull([circ(6.0, (6.0, 0)), circ(3.2, (head0 - 25.0, 0))])
    neck = CS.batch_hull([circ(3.2, (head0 - 25.0, 0)), circ(3.4, (head0, 0)), rect(L - tine_len - 3.0, -W / 2, L - tine_len, W / 2)])
    shoulder = CS.batch_hull([circ(3.4, (head0 - 2.0, 0)), rect(L - tine_len - 4.0, -W / 2, L - tine_len + 1.0, W / 2)])
    gap = 2.6
    tw = (W - (nt - 1) * gap) / nt
    tines = []
    for i in range(nt):
        y0 = -W / 2 + i * (tw + gap)
        tines.append(CS.batch_hull([rect(L - tine_len - 0.5, y0, L - tine_len + 2.0, y0 + tw), circ(tw / 2, (L - tw / 2, y0 + tw / 2), 12)]))
    outline = cs_union(handle, neck, shoulder, *tines)
    solid = extrude(outline, t)
    # concave-up bend: handle end and tines raised, total height ~H
    a = H - t
    return lift_x(solid, lambda x: a * (((x - 0.55 * L) / (0.55 * L)) ** 2), refine_mm=5.0)


def make_spoon(p) -> Manifold:
    L = 197.0
    bw, bl, depth = 43.0 * p["bowl"] / 2, 58.0 * p["bowl"] / 2, 9.0 * p["depth"]
    t = 2.2
    bx = L - bl
    outer = ellipsoid(bl, bw, depth, (bx, 0, 0), 40)
    inner = ellipsoid(bl - t, bw - t, depth - t, (bx, 0, 0.01), 40)
    bowl = (outer - inner).trim_by_plane([0, 0, -1], 0.0)  # keep z <= 0
    handle2d = CS.batch_hull([circ(6.0, (6.0, 0)), circ(2.8, (bx - bl * 0.6, 0))])
    handle = extrude(handle2d, 3.0, z0=-3.0)
    rise = 21.0 - depth
    handle = lift_x(handle, lambda x: rise * np.clip((bx - bl - x) / (bx - bl), 0, 1) ** 1.6, refine_mm=5.0)
    return union(bowl, handle)


def make_knife(p) -> Manifold:
    hl = 95.0 * p["handle"]
    L = 215.0
    handle = rbox(hl, 18.0, 16.0, 6.0, (hl / 2, 0, 0))
    bolster = rbox(8.0, 19.0, 6.0, 2.0, (hl + 2.0, 0, 0))
    bh = 20.0 * p["blade_h"]
    blade2d = poly([(hl - 2, bh / 2 - 1), (L - 18, bh / 2 - 1), (L - 6, bh / 2 - 3), (L, bh / 2 - 6),
                    (L - 20, -bh / 2 + 6), (L - 70, -bh / 2 + 1), (hl + 10, -bh / 2), (hl - 2, -bh / 2 + 1)])
    blade = extrude(blade2d, 2.2)
    return union(handle, bolster, blade)


def make_large_marker(p) -> Manifold:
    r, L = 9.3, 122.0
    cap_l = 40.0 * p["cap"]
    body = cyl(r, L - cap_l - 6.0, (0, 0, (L - cap_l - 6.0) / 2), n=28)
    end = cyl(r - 0.8, 4.0, (0, 0, -1.5), n=28)
    cap = union(cyl(10.0, cap_l - 4.0, (0, 0, L - cap_l + (cap_l - 4.0) / 2 - 4.0), n=28),
                ellipsoid(10.0, 10.0, 4.0, (0, 0, L - 8.0), 28))
    ring = cyl(10.0, 2.0, (0, 0, L - cap_l - 5.0), n=28)
    return union(body, end, cap, ring)


def make_small_marker(p) -> Manifold:
    r, L = 8.0, 110.0
    cap_l = 42.0 * p["cap"]
    body = union(cyl(r, L - cap_l, (0, 0, (L - cap_l) / 2), n=24), cyl(r * 0.7, 6.0, (0, 0, -2.0), r2=r, n=24))
    rc = 10.5
    cap = union(cyl(rc, cap_l, (0, 0, L - cap_l / 2 - 4.0), n=24), ellipsoid(rc, rc, 4.0, (0, 0, L - 4.0), 24))
    clip = union(rbox(7.0, 2.6, cap_l * 0.75, 1.2, (0, rc + 2.8, L - 4.0 - cap_l * 0.42)),
                 rbox(7.0, 4.5, 6.0, 1.5, (0, rc + 1.0, L - 6.0)))
    return union(body, cap, clip)


def _screwdriver(p, tip: str) -> Manifold:
    L = 218.0
    hl = 95.0 * p["handle"]
    R = 17.5 * p["grip"]
    # 12-sided grip (with flutes): the screwdriver rests on a flat instead of rolling
    handle = union(cyl(R, hl - 10.0, ((hl - 10.0) / 2 + 8.0, 0, 0), "x", n=12).rotate([15, 0, 0]),
                   ellipsoid(8.0, R * 0.9, R * 0.9, (8.0, 0, 0), 24),
                   cyl(R * 0.9, 12.0, (hl + 3.0, 0, 0), "x", r2=R * 0.5, n=36))
    flutes = [cyl(3.5, hl - 25.0, ((hl - 25.0) / 2 + 14.0, R * math.cos(a), R * math.sin(a)), "x", n=12)
              for a in np.linspace(0, 2 * math.pi, 7)[:-1]]
    handle = handle - union(flutes)
    handle = handle.scale([1, 1, 36.0 / 35.0])
    shaft_r = 3.2
    shaft = cyl(shaft_r, L - hl - 12.0, ((L - 12.0 + hl) / 2 + 1.0, 0, 0), "x", n=16)
    if tip == "flat":
        tipm = Manifold.batch_hull([cyl(shaft_r, 1.0, (L - 12.0, 0, 0), "x", n=16), box(1.0, 7.0, 0.9, (L - 0.5, 0, 0))])
    else:
        cone = cyl(shaft_r, 11.0, (L - 5.5, 0, 0), "x", r2=0.4, n=16)
        cross = union(box(11.0, 7.0, 1.6, (L - 5.5, 0, 0)), box(11.0, 1.6, 7.0, (L - 5.5, 0, 0)))
        tipm = union(cone ^ cross, cyl(1.3, 11.0, (L - 5.5, 0, 0), "x", r2=0.3, n=12))
    return union(handle, shaft, tipm)


def make_flat_screwdriver(p) -> Manifold:
    return _screwdriver(p, "flat")


def make_phillips_screwdriver(p) -> Manifold:
    return _screwdriver(p, "phillips")


def make_dice(p) -> Manifold:
    s = 17.0
    cube = rbox(s, s, 18.0 * p["height"] / 1.0, 2.4 * p["round"], n=10)
    h = cube.bounding_box()
    half = [s / 2, s / 2, (h[5] - h[2]) / 2]
    d = 4.4
    layouts = {
        1: [(0, 0)], 2: [(-1, -1), (1, 1)], 3: [(-1, -1), (0, 0), (1, 1)],
        4: [(-1, -1), (-1, 1), (1, -1), (1, 1)], 5: [(-1, -1), (-1, 1), (0, 0), (1, -1), (1, 1)],
        6: [(-1, -1), (-1, 0), (-1, 1), (1, -1), (1, 0), (1, 1)],
    }
    faces = [(2, +1, 1), (2, -1, 6), (0, +1, 2), (0, -1, 5), (1, +1, 3), (1, -1, 4)]
    pips = []
    for ax, sign, value in faces:
        others = [a for a in range(3) if a != ax]
        for u, v in layouts[value]:
            c = [0.0, 0.0, 0.0]
            c[ax] = sign * (half[ax] + 0.35)
            c[others[0]] = u * d
            c[others[1]] = v * d
            pips.append(sph(1.5, c, 10))
    return cube - union(pips)


def make_plastic_bolt(p) -> Manifold:
    L = 90.0 * p["length"]
    R = 12.5
    hh = 9.0
    head = cyl(R, hh, (0, 0, hh / 2), n=6) ^ cyl(R * 1.0, hh, (0, 0, hh / 2), r2=R * 0.8, n=36)
    rs = 5.6 * p["shank"]
    plain = cyl(rs, 12.0, (0, 0, hh + 6.0 - 0.1), n=24)
    thread_len = L - hh - 12.0
    z0 = hh + 12.0 - 0.2
    shank = cyl(rs, thread_len, (0, 0, z0 + thread_len / 2), n=20)
    pitch = 4.0
    grooves = [cyl(rs + 1.0, 1.6, (0, 0, z), n=20) - cyl(rs * 0.82, 2.0, (0, 0, z), n=20)
               for z in np.arange(z0 + 3.0, z0 + thread_len - 1.5, pitch)]
    tip = cyl(rs * 0.82, 1.0, (0, 0, z0 + thread_len + 0.4), n=20)
    return union(head, plain, shank - union(grooves), tip).rotate([0, 90, 0])


def make_plastic_nut(p) -> Manifold:
    R = 12.5 * p["size"]
    h = 15.0 * p["height"]
    hexm = cyl(R, h, (0, 0, 0), n=6)
    # 30-degree chamfer on both faces: only the hexagon's corners are trimmed
    c = min(0.25 * R, 0.45 * h)
    chamfer = union(cyl(R * 0.93 + c, c, (0, 0, h / 2 - c / 2), r2=R * 0.93, n=36),
                    cyl(R * 0.93, c, (0, 0, -h / 2 + c / 2), r2=R * 0.93 + c, n=36),
                    cyl(R * 2.0, h - 2 * c + 0.02, (0, 0, 0), n=36))
    hole = cyl(R * 0.48, h + 2.0, n=24)
    return (hexm ^ chamfer) - hole


def make_key(p) -> Manifold:
    t = 3.0
    rb = 12.5 * p["bow"]
    bow = circ(rb, (rb, 0), 32)
    hole = circ(3.5, (rb * 0.55, 0), 16)
    L = 60.0
    bw = 8.0 * p["blade"]
    shoulder = rect(2 * rb - 3.0, -bw / 2 - 2.5, 2 * rb + 3.0, bw / 2 + 2.5)
    blade = poly([(2 * rb, -bw / 2), (L - 3.0, -bw / 2), (L, -bw / 2 + 3.0), (L, bw / 2), (2 * rb, bw / 2)])
    notches = []
    n = int(p["teeth"])
    x0 = 2 * rb + 6.0
    span = L - 6.0 - x0
    for i in range(n):
        cx = x0 + (i + 0.5) * span / n
        notches.append(poly([(cx - 2.2, -bw / 2 - 0.1), (cx + 2.2, -bw / 2 - 0.1), (cx, -bw / 2 + 2.4 + 0.6 * (i % 2))]))
    groove = rect(2 * rb + 4.0, 0.2, L - 4.0, 1.4)
    outline = cs_union(bow, shoulder, blade) - cs_union(hole, *notches)
    key = extrude(outline, t)
    return key - extrude(groove, 1.0, z0=t / 2 - 0.8)


def make_lego_duplo(p) -> Manifold:
    nx, ny = int(p["studs_x"]), 2
    pitch = 16.0
    sx, sy, sz = nx * pitch + 0.8, ny * pitch + 0.8, 19.2 * p["height"]
    body = rbox(sx, sy, sz, 0.8, (0, 0, sz / 2), n=8)
    # solid body (the real brick is hollow underneath; the mass is the real one)
    recess = box(sx - 6.0, sy - 6.0, 2.0, (0, 0, 0.99))
    studs = [cyl(4.7, 4.6, ((i - (nx - 1) / 2) * pitch, (j - (ny - 1) / 2) * pitch, sz + 2.3 - 0.01), n=20)
             for i in range(nx) for j in range(ny)]
    return union(body - recess, *studs)


# --------------------------------------------------------------------------- GDS builders


def _bottle_profile(R, H, shoulder_z, neck_r, neck_z, waist=1.0, base_round=6.0):
    pts = [(0.0, 0.0), (R - base_round, 0.0)]
    for a in np.linspace(-math.pi / 2, 0, 5)[1:]:
        pts.append((R - base_round + base_round * math.cos(a), base_round + base_round * math.sin(a)))
    if waist != 1.0:
        zs = np.linspace(base_round + 5, shoulder_z, 7)
        for z in zs[1:-1]:
            f = 1.0 - (1.0 - waist) * math.sin(math.pi * (z - zs[0]) / (zs[-1] - zs[0]))
            pts.append((R * f, float(z)))
    pts.append((R, shoulder_z))
    for a in np.linspace(0, 1, 7)[1:]:
        r = neck_r + (R - neck_r) * math.cos(a * math.pi / 2)
        z = shoulder_z + (neck_z - shoulder_z) * math.sin(a * math.pi / 2)
        pts.append((r, z))
    pts.append((0.0, neck_z))
    return pts


def make_mustard_bottle(p) -> Manifold:
    W, D, H = 99.0, 60.0 * p["depth"], 196.0
    body = revolve(_bottle_profile(W / 2, 165.0, 140.0, 14.0, 170.0, waist=0.94), 40).scale([1, D / W, 1])
    neck = cyl(12.0, 10.0, (0, 0, 168.0), n=28)
    cap = union(cyl(15.0, 14.0, (0, 0, 177.0), n=28), cyl(15.0, 12.0, (0, 0, 189.0), r2=6.0, n=28).rotate([0, 0, 0]))
    # slanted nozzle tip: cone leaning to one side
    nozzle = cyl(4.0, 10.0, (0, 0, 0), r2=2.0, n=16).rotate([0, 25, 0]).translate([4.0, 0, H - 6.0])
    return union(body, neck, cap, nozzle)


def make_bleach_cleanser(p) -> Manifold:
    W, D, H = 104.0, 72.0 * p["depth"], 257.0
    body = revolve(_bottle_profile(W / 2, 215.0, 180.0, 15.0, 222.0, waist=0.9), 40).scale([1, D / W, 1])
    cap_h = H - 222.0 + 2.0
    cap = cyl(16.0, cap_h, (0, 0, H - cap_h / 2), n=30)
    ribs = [cyl(1.2, cap_h - 6.0, (16.0 * math.cos(a), 16.0 * math.sin(a), H - cap_h / 2 - 1.0), n=8)
            for a in np.linspace(0, 2 * math.pi, 19)[:-1]]
    return union(body, cap - union(ribs))


def make_windex_bottle(p) -> Manifold:
    W, D = 83.0, 60.0
    bh = 190.0 * p["body"]
    body = revolve(_bottle_profile(W / 2, bh, bh - 35.0, 13.0, bh + 5.0, waist=0.88), 40).scale([1, D / W, 1])
    neck = cyl(13.5, 26.0, (0, 0, bh + 14.0), n=28)
    head_z = bh + 24.0
    head_h = 270.0 - head_z
    head = Manifold.batch_hull([rbox(28.0, 36.0, head_h * 0.55, 6.0, (0, 0, head_z + head_h * 0.275)),
                                rbox(24.0, 16.0, 22.0, 5.0, (0, 55.0, 270.0 - 11.0)),
                                rbox(26.0, 20.0, 10.0, 4.0, (0, -12.0, 270.0 - 5.0))])
    trigger = Manifold.batch_hull([rbox(10.0, 9.0, 8.0, 3.0, (0, 46.0, head_z - 4.0)), rbox(10.0, 9.0, 8.0, 3.0, (0, 38.0, head_z + 22.0))])
    nozzle = cyl(5.0, 8.0, (0, 64.0, 270.0 - 11.0), "y", n=12)
    return union(body, neck, head, trigger, nozzle)


def _ring_handle(shape, span_z, reach, thick, z_mid, x_attach):
    """Handle loop in the x-z plane attached at x=x_attach (pointing +x)."""
    if shape == "round":
        R = span_z / 2
        ring = CS.circle(R, 40) - CS.circle(R - thick, 40)
        ring = ring.scale([reach / R, 1.0])
        ring = ring ^ rect(0.0, -R - 1, reach + 1, R + 1)
        ring = ring.translate([x_attach - thick * 0.4, z_mid])
    else:  # "square": rounded-rectangle loop
        outer = rect(0.0, -span_z / 2, reach, span_z / 2).offset(-6.0, mf.JoinType.Round, 2.0, 16).offset(6.0, mf.JoinType.Round, 2.0, 16)
        inner = rect(-thick, -span_z / 2 + thick, reach - thick, span_z / 2 - thick).offset(-4.0, mf.JoinType.Round, 2.0, 16).offset(4.0, mf.JoinType.Round, 2.0, 16)
        ring = (outer - inner).translate([x_attach - thick * 0.4, z_mid])
    return ring


def make_mug(p):
    R, H, wall, n = 44.0 * p["radius"], 81.0, 5.0, 32
    outer = [(0.0, 0.0), (R - 2.0, 0.0), (R, 2.0), (R, H)]
    body = vessel(outer, wall, n)
    handle2d = _ring_handle(p["handle"], 58.0 * p["handle_h"], 24.0, 8.0, H * 0.52, R)
    handle = extrude_xz(handle2d, 12.0)
    handle = Manifold.batch_boolean([handle, cyl(R - 1.0, H - 1.0, (0, 0, H / 2), n=n)], mf.OpType.Subtract)
    return union(body, handle), {"sectors": n, "z_mm": [2.0, wall + 0.2]}


def make_pitcher_base(p):
    R = 66.0 * p["radius"]
    H = 249.0
    wall, n = 4.0, 28
    outer = [(0.0, 0.0), (R * 0.9, 0.0), (R, 30.0), (R, 120.0), (R * 0.86, 215.0), (R * 0.88, H)]
    body = vessel(outer, wall, n)
    handle2d = _ring_handle("square", 150.0, 32.0, 13.0, 150.0, R * 0.9)
    handle = extrude_xz(handle2d, 20.0)
    handle = handle - revolve([(0, 0), (R * 0.9 - 2.0, 0), (R - 2.0, 30.0), (R - 2.0, 120.0), (R * 0.86 - 2.0, 215.0), (R * 0.88 - 2.0, H + 1), (0, H + 1)], n)
    # spout: a lip on the rim opposite the handle
    spout = (Manifold.batch_hull([box(2.0, 40.0, 26.0, (-R * 0.88 + 1.0, 0, H - 14.0)), box(2.0, 18.0, 2.0, (-R * 0.88 - 10.0, 0, H - 1.0))])
             - Manifold.batch_hull([box(2.0, 34.0, 22.0, (-R * 0.88 + 4.0, 0, H - 10.0)), box(2.0, 12.0, 2.0, (-R * 0.88 - 7.0, 0, H + 1.0))]))
    spout = spout - revolve([(0, 0), (R * 0.86 - 4.0, 0), (R * 0.86 - 4.0, H + 2), (0, H + 2)], n)
    return union(body, handle, spout), {"sectors": n, "z_mm": [wall + 0.2, 30.0, 120.0, 215.0]}


def make_power_drill(p) -> Manifold:
    hz = 160.0
    hr = 30.0
    housing = Manifold.batch_hull([sph(hr, (hr, 0, hz), 24), cyl(hr, 4.0, (110.0, 0, hz), "x", n=32), cyl(23.0, 4.0, (148.0, 0, hz), "x", n=32)])
    chuck = union(cyl(17.0, 24.0, (162.0, 0, hz), "x", n=28), cyl(17.0, 10.0, (179.0, 0, hz), "x", r2=7.0, n=28), cyl(3.0, 6.0, (186.0, 0, hz), "x", n=12))
    grip_len = hz - 25.0
    gw = 42.0 * p["grip"]
    grip = rbox(gw, 36.0, grip_len, 14.0, (0, 0, 0)).rotate([0, -14.0, 0]).translate([62.0, 0, 25.0 + grip_len / 2])
    trigger = Manifold.batch_hull([rbox(14.0, 14.0, 10.0, 4.0, (90.0, 0, hz - 40.0)), rbox(14.0, 14.0, 10.0, 4.0, (78.0, 0, hz - 22.0))])
    batt = rbox(100.0 * p["battery"], 58.0, 38.0, 6.0, (70.0, 0, 19.0))
    return union(housing, chuck, grip, trigger, batt)


def make_scissors(p) -> Manifold:
    bl = 115.0 * p["blade"]
    t = 2.6
    blade = poly([(-4.0, 0.0), (-1.0, -6.0), (bl * 0.5, -5.0), (bl, -0.8), (bl, 0.5), (bl * 0.4, 6.0), (-4.0, 4.0)])
    z1 = 5.0
    b1 = extrude(blade.rotate(4.0) + circ(7.0, (0, 0)), t, z0=z1)
    b2 = extrude(blade.mirror([0, 1]).rotate(-4.0) + circ(7.0, (0, 0)), t, z0=z1 + t)
    rw = 12.0
    parts = [b1, b2]
    for side, ra, rb_ in ((1, 20.0, 17.5), (-1, 24.0 * p["ring"], 17.5)):
        c = (-62.0, side * 27.0)
        ring = circ(1.0, (0, 0), 36).scale([ra, rb_]) - circ(1.0, (0, 0), 36).scale([ra - 5.5, rb_ - 5.5])
        ring = ring.translate(list(c))
        arm = stroke([(0.0, 0.0), (-22.0, side * 10.0), (c[0] + ra * 0.7, c[1] - side * rb_ * 0.55)], 4.0)
        zc = z1 + t / 2 if side > 0 else z1 + 1.5 * t
        parts.append(extrude(cs_union(ring, arm), rw, z0=zc - rw / 2))
    parts.append(cyl(4.5, 2 * t + 3.0, (0, 0, z1 + t)))
    return union(parts).rotate([0, 0, 90])


def make_hammer(p) -> Manifold:
    hl = 305.0 * p["handle"]
    handle = rbox(28.0, hl, 22.0, 9.0, (0, hl / 2, 0))
    grip = rbox(31.0, 110.0, 25.0, 10.0, (0, 55.0, 0))
    hy = hl + 16.5 - 4.0
    head_body = rbox(36.0, 33.0, 33.0, 3.0, (0, hy, 0))
    neck = cyl(13.0, 20.0, (-28.0, hy, 0), "x", n=28)
    face = cyl(16.0, 12.0, (-44.0, hy, 0), "x", n=28)
    claw2d = poly([(18.0, -16.5), (18.0, 16.5), (40.0, 14.0), (62.0, 6.0), (79.0, -8.0), (76.0, -14.0), (55.0, -8.0), (30.0, -16.5)])
    claw = extrude_xz(claw2d, 28.0).rotate([90, 0, 0]).translate([0, hy, 0])
    slot = box(50.0, 50.0, 5.0, (60.0, hy - 20.0, 0))
    return union(handle, grip, head_body, neck, face, claw - slot)


def make_adjustable_wrench(p) -> Manifold:
    L = 204.0
    hw = 24.0 * p["handle_w"]
    hr = 30.0
    hx = L - hr - 4.0
    handle2d = CS.batch_hull([circ(hw / 2, (hw / 2, 0), 24), circ(hw / 2 * 1.1, (hx - 30.0, 0), 24)]) - circ(5.0, (hw / 2 + 2.0, 0), 16)
    head2d = CS.batch_hull([circ(hr, (hx, 0), 40), circ(hw / 2 * 1.2, (hx - 40.0, 0), 24)])
    jaw = rect(hx - 2.0, -9.0 * p["jaw"], L + 5.0, 9.0 * p["jaw"])
    head2d = head2d - jaw - circ(9.0 * p["jaw"], (hx - 2.0, 0), 24)
    handle = extrude(handle2d, 11.0)
    head = extrude(head2d, 15.0)
    worm = cyl(6.0, 16.0, (hx - 10.0, -hr + 9.0, 0), "x", n=16)
    return union(handle, head, worm) - box(40.0, 60.0, 4.0, (L + 16.0, 0, 0))


def _spring_clamp(p, L, spread, width, arm_t) -> Manifold:
    piv = 0.38 * L
    ys = spread / 2 - arm_t
    top = [(0.0, 2.0), (piv * 0.5, arm_t * 0.9), (piv, arm_t * 1.3), (piv + (L - piv) * 0.55, ys * 0.72), (L - arm_t, ys)]
    arm = stroke(top, arm_t, 12)
    jaw_pad = rect(-2.0, 0.6, piv * 0.45, arm_t * 1.6)
    arm_cs = cs_union(arm, jaw_pad)
    a1 = extrude(arm_cs, width)
    a2 = extrude(arm_cs.mirror([0, 1]), width * 0.86)
    spring = cyl(arm_t * 1.45, width * 0.95, (piv, 0, 0), n=28)
    grips = [extrude(stroke(top[3:], arm_t * 1.25, 12), width * 0.8), extrude(stroke(top[3:], arm_t * 1.25, 12).mirror([0, 1]), width * 0.7)]
    return union(a1, a2, spring, *grips)


def make_medium_clamp(p) -> Manifold:
    return _spring_clamp(p, 86.0 * p["length"], 79.0, 27.0, 4.5)


def make_large_clamp(p) -> Manifold:
    return _spring_clamp(p, 166.0 * p["length"], 124.0, 39.0, 6.5)


def make_spatula(p) -> Manifold:
    hl = 200.0 * p["handle"]
    handle = rbox(hl, 25.0, 14.0, 6.0, (hl / 2, 0, 0)) - cyl(4.0, 20.0, (12.0, 0, 0), n=16)
    bl, bw = 314.0 - hl, 86.0 * p["blade_w"]
    neck2d = CS.batch_hull([circ(5.0, (0, 0), 16), rect(22.0, -bw * 0.35, 26.0, bw * 0.35)])
    blade2d = CS.batch_hull([rect(22.0, -bw * 0.38, 26.0, bw * 0.38), rect(bl - 3.0, -bw / 2, bl, bw / 2)]).offset(-2.0).offset(2.0)
    slots = [rect(38.0, y - 2.5, bl - 14.0, y + 2.5).offset(1.5) for y in np.linspace(-bw * 0.3, bw * 0.3, 4)]
    blade2d = cs_union(neck2d, blade2d) - cs_union(*slots)
    blade = extrude(blade2d, 3.0).rotate([0, 11.0, 0]).translate([hl - 8.0, 0, 0])
    return union(handle, blade)


def make_padlock(p) -> Manifold:
    W, T = 56.0, 30.0
    bh = 45.0 * p["body"]
    body = rbox(W, T, bh, 5.0, (0, 0, bh / 2))
    keyhole = union(cyl(2.5, 6.0, (0, -T / 2, bh * 0.45), "y", n=12), box(1.8, 6.0, 6.0, (0, -T / 2, bh * 0.45 - 3.0)))
    rs = 5.0 * p["shackle"]
    span = 18.0
    leg_top = 72.0 - span - rs
    legs = [cyl(rs, leg_top - bh + 4.0, (x, 0, (leg_top + bh - 4.0) / 2), n=20) for x in (-span, span)]
    arch = (CS.circle(rs, 16).translate([span, 0]).revolve(40, 180.0)).rotate([90, 0, 0]).translate([0, 0, leg_top])
    return union(body - keyhole, *legs, arch)


def _can(R, H, lip=1.2, recess=1.5, n=48, ribs=0) -> Manifold:
    body = cyl(R - 0.8, H - 2 * 2.5, (0, 0, H / 2), n=n)
    rim_b = cyl(R, 2.5 + 0.01, (0, 0, 1.25), n=n, r2=R)
    rim_t = cyl(R, 2.5 + 0.01, (0, 0, H - 1.25), n=n)
    can = union(body, rim_b, rim_t)
    can = can - cyl(R - lip - 1.0, recess + 0.01, (0, 0, H - recess / 2 + 0.005), n=n)
    can = can - cyl(R - lip - 1.0, recess + 0.01, (0, 0, recess / 2 - 0.005), n=n)
    if ribs:
        grooves = [cyl(R + 1.0, 1.2, (0, 0, z), n=n) - cyl(R - 1.3, 2.0, (0, 0, z), n=n)
                   for z in np.linspace(H * 0.25, H * 0.75, ribs)]
        can = can - union(grooves)
    return can


def make_tuna_can(p) -> Manifold:
    H = 34.0 * p["height"]
    can = _can(43.5, H, recess=2.0)
    tab = extrude(circ(6.0, (0, 0), 20) - circ(4.0, (0, 0), 20), 1.2, z0=H - 2.0).translate([0, 20.0, 0])
    rivet = cyl(3.0, 1.2, (0, 12.0, H - 1.4), n=12)
    return union(can, tab, rivet)


def make_tomato_soup_can(p) -> Manifold:
    return _can(34.5, 103.0 * p["height"], ribs=3)


def make_master_chef_can(p) -> Manifold:
    return _can(51.5, 142.0 * p["height"], ribs=0)


def _box(sx, sy, sz, r=1.5) -> Manifold:
    return rbox(sx, sy, sz, r, n=8)


def make_sugar_box(p) -> Manifold:
    return _box(49.0 * p["thin"], 95.0 * p["wide"], 178.0)


def make_pudding_box(p) -> Manifold:
    return _box(41.0 * p["thin"], 92.0 * p["wide"], 115.0)


def make_gelatin_box(p) -> Manifold:
    return _box(31.0 * p["thin"], 75.0 * p["wide"], 91.0)


def make_cracker_box(p) -> Manifold:
    return _box(72.0 * p["thin"], 164.0 * p["wide"], 217.0)


def make_wood_block(p) -> Manifold:
    return _box(93.0 * p["thin"], 94.0 * p["wide"], 210.0, r=1.0)


def make_banana(p) -> Manifold:
    L = 215.0
    r = 19.0 * p["thick"]
    prof = [(0.0, 0.0), (2.5, 1.0), (6.0, 5.0), (12.0, 16.0), (16.5, 35.0), (r, 70.0), (r, 130.0), (r * 0.93, 165.0),
            (r * 0.72, 185.0), (r * 0.42, 197.0), (4.2, 202.0), (3.6, L), (0.0, L)]
    straight = revolve(prof, 7).rotate([0, 90, 0]).translate([-L / 2, 0, 0])
    straight = straight.scale([1, 1, 0.92])
    return bend_x(straight, 115.0 * p["curve"], refine_mm=5.0)


def make_sponge(p) -> Manifold:
    t = 20.0 * p["thick"]
    foam = rbox(112.0, 81.0 * p["wide"], t * 0.72, 3.0, (0, 0, -t * 0.14))
    scrub = rbox(110.0, 81.0 * p["wide"] - 2.0, t * 0.3, 1.5, (0, 0, t * 0.35))
    return union(foam, scrub)


def make_bowl(p):
    R, H = 81.0 * p["radius"], 55.0 * p["depth"]
    rb, wall, n = 38.0, 4.0, 24
    pts = [(0.0, 0.0), (rb, 0.0)]
    for phi in np.linspace(0, math.pi / 2, 6)[1:]:
        pts.append((rb + (R - rb) * math.sin(phi), H * (1 - math.cos(phi))))
    body = vessel(pts, wall, n)
    return body, {"sectors": n, "z_mm": [wall + 0.2] + [z for _, z in pts[2:-1]]}


def make_cup(p):
    Rb, Rt, H = 25.0, 29.5, 63.0 * p["height"]
    wall, n = 2.5, 24
    body = vessel([(0.0, 0.0), (Rb - 2.0, 0.0), (Rb, 2.0), (Rt, H)], wall, n)
    lip = cyl(Rt + 0.8, 3.0, (0, 0, H - 1.5), n=n) - cyl(Rt - 1.8, 4.0, (0, 0, H - 1.5), n=n)
    return union(body, lip), {"sectors": n, "z_mm": [2.0, wall + 0.2, H - 3.3]}


def make_potted_meat_can(p) -> Manifold:
    W, D, H = 84.0, 59.0 * p["thin"], 104.0
    body = extrude(rect(-W / 2, -D / 2, W / 2, D / 2).offset(-14.0).offset(14.0), H, z0=0.0)
    lid = extrude(rect(-W / 2, -D / 2, W / 2, D / 2).offset(-14.0).offset(14.0).offset(-3.0), 2.0, z0=H - 1.5)
    key = extrude(circ(5.0, (W / 2 - 14.0, 0), 16) - circ(3.0, (W / 2 - 14.0, 0), 16), 2.0, z0=H - 1.6)
    return union(body - lid, key)


def make_apple(p) -> Manifold:
    R = 38.0 * p["size"]
    pts = []
    for th in np.linspace(0, math.pi, 17):
        r = R * math.sin(th) * (1.0 - 0.06 * math.cos(th))
        z = -R * 0.95 * math.cos(th)
        pts.append((r, z))
    pts[0] = (0.0, pts[0][1])
    pts[-1] = (0.0, pts[-1][1])
    apple = revolve(pts, 32)
    apple = apple - sph(R * 0.28, (0, 0, R * 0.95 + R * 0.12), 16) - sph(R * 0.2, (0, 0, -R * 0.95 - R * 0.08), 12)
    stem = cyl(1.6, 16.0, (0, 0, 0), n=8).rotate([12, 0, 0]).translate([0, 1.5, R * 0.95])
    return union(apple, stem)


def make_foam_brick(p) -> Manifold:
    b = rbox(52.0, 53.0 * p["wide"], 78.0, 5.0, (0, 0, 0), n=10)
    holes = [cyl(9.0, 16.0, (0, y, 39.0), n=24) for y in (-13.0, 13.0)]
    return b - union(holes)


def make_rubiks_cube(p) -> Manifold:
    s = 58.0 * p["size"]
    cube = rbox(s, s + 1.0, s + 2.0, 3.0, n=10)
    cuts = []
    for ax in range(3):
        for k in (-1, 1):
            c = [0.0, 0.0, 0.0]
            c[ax] = k * s / 6
            size = [s + 10.0] * 3
            size[ax] = 1.4
            inner = [s - 3.2] * 3
            inner[ax] = 2.0
            cuts.append(box(*size, c) - box(*inner, c))
    return cube - union(cuts)


def make_sphere_ball(R, seam=False):
    ball = Manifold.sphere(R, 40)
    if seam:
        # a shallow seam groove along the classic two-lobed curve
        t = np.linspace(0, 2 * math.pi, 73)[:-1]
        a = 0.45
        pts = np.stack([np.cos(t) + a * np.cos(3 * t), np.sin(t) - a * np.sin(3 * t), 2 * math.sqrt(a) * np.sin(2 * t)], 1)
        pts = pts / np.linalg.norm(pts, axis=1, keepdims=True) * R
        beads = [sph(1.2, tuple(q), 8) for q in pts]
        ball = ball - union(beads)
    return ball


def make_baseball(p) -> Manifold:
    return make_sphere_ball(37.0, seam=True)


def make_tennis_ball(p) -> Manifold:
    return make_sphere_ball(34.0, seam=True)


def make_golf_ball(p) -> Manifold:
    R = 21.5
    ball = Manifold.sphere(R, 40)
    # a few rows of dimples
    dimples = []
    for lat in np.linspace(-60, 60, 5):
        n = int(10 * math.cos(math.radians(lat))) + 2
        for lon in np.linspace(0, 360, n + 1)[:-1] + (lat % 20):
            la, lo = math.radians(lat), math.radians(lon)
            c = (R + 1.6) * np.array([math.cos(la) * math.cos(lo), math.cos(la) * math.sin(lo), math.sin(la)])
            dimples.append(sph(2.4, tuple(c), 8))
    return ball - union(dimples)


# --------------------------------------------------------------------------- the families

_GSS = "GSS"
_GDS = "GDS"
_L = "large"

_SHELL = {"threshold": 0.05, "max_convex_hull": 6}

FAMILIES: tuple[Family, ...] = (
    # ---- small-only
    Family("fork", "030_fork", _GSS, (198, 27, 16), 34.0, (0.78, 0.78, 0.82, 1), make_fork,
           {"width": 1.0, "tines": 4, "tine_len": 1.0}, {"width": (0.9, 1.1), "tines": [3, 4], "tine_len": (0.85, 1.1)},
           precut={"grid_mm": 12.0}),
    Family("spoon", "031_spoon", _GSS, (197, 43, 21), 30.0, (0.78, 0.78, 0.82, 1), make_spoon,
           {"bowl": 1.0, "depth": 1.0}, {"bowl": (0.9, 1.1), "depth": (0.85, 1.15)}, precut={"grid_mm": 14.0}),
    Family("knife", "032_knife", _GSS, (215, 20, 16), 31.0, (0.75, 0.75, 0.8, 1), make_knife,
           {"handle": 1.0, "blade_h": 1.0}, {"handle": (0.9, 1.1), "blade_h": (0.85, 1.1)}, precut={"grid_mm": 25.0}),
    Family("large_marker", "040_large_marker", _GSS, (20, 20, 122), 15.8, (0.15, 0.25, 0.8, 1), make_large_marker,
           {"cap": 1.0}, {"cap": (0.85, 1.15)}),
    Family("small_marker", "041_small_marker", _GSS, (21, 25, 110), 8.2, (0.85, 0.15, 0.15, 1), make_small_marker,
           {"cap": 1.0}, {"cap": (0.85, 1.15)}),
    Family("flat_screwdriver", "044_flat_screwdriver", _GSS, (218, 35, 36), 97.0, (0.95, 0.75, 0.1, 1), make_flat_screwdriver,
           {"handle": 1.0, "grip": 1.0}, {"handle": (0.9, 1.1), "grip": (0.9, 1.05)}),
    Family("phillips_screwdriver", "043_phillips_screwdriver", _GSS, (218, 35, 36), 98.4, (0.8, 0.12, 0.12, 1), make_phillips_screwdriver,
           {"handle": 1.0, "grip": 1.0}, {"handle": (0.9, 1.1), "grip": (0.9, 1.05)}),
    Family("dice", "062_dice", _GSS, (17, 17, 18), 5.2, (0.95, 0.95, 0.92, 1), make_dice,
           {"height": 1.0, "round": 1.0}, {"height": (0.95, 1.05), "round": (0.7, 1.2)}),
    Family("plastic_bolt", "046_plastic_bolt", _GSS, (90, 25, 25), 3.6, (0.3, 0.5, 0.95, 1), make_plastic_bolt,
           {"length": 1.0, "shank": 1.0}, {"length": (0.8, 1.1), "shank": (0.9, 1.1)}),
    Family("plastic_nut", "047_plastic_nut", _GSS, (25, 25, 15), 1.0, (0.3, 0.5, 0.95, 1), make_plastic_nut,
           {"size": 1.0, "height": 1.0}, {"size": (0.9, 1.1), "height": (0.85, 1.1)}),
    Family("key", "039_key", _GSS, (60, 25, 3), 10.1, (0.85, 0.7, 0.3, 1), make_key,
           {"bow": 1.0, "blade": 1.0, "teeth": 5}, {"bow": (0.85, 1.05), "blade": (0.9, 1.1), "teeth": [4, 5, 6]},
           coacd={"threshold": 0.035}),
    Family("lego_duplo", "073-a_lego_duplo", _GSS, (65, 33, 25), 15.0, (0.9, 0.1, 0.1, 1), make_lego_duplo,
           {"studs_x": 4, "height": 1.0}, {"studs_x": [3, 4], "height": (0.9, 1.1)}, size_range=(0.9, 1.05)),
    # ---- diverse scales
    Family("mustard_bottle", "006_mustard_bottle", _GDS, (60, 99, 196), 603.0, (0.98, 0.85, 0.05, 1), make_mustard_bottle,
           {"depth": 1.0}, {"depth": (0.9, 1.1)}),
    Family("bleach_cleanser", "021_bleach_cleanser", _GDS, (72, 104, 257), 1131.0, (0.95, 0.95, 0.95, 1), make_bleach_cleanser,
           {"depth": 1.0}, {"depth": (0.9, 1.1)}),
    Family("windex_bottle", "022_windex_bottle", _GDS, (83, 95, 270), 1022.0, (0.2, 0.55, 0.95, 1), make_windex_bottle,
           {"body": 1.0}, {"body": (0.92, 1.05)}),
    Family("mug", "025_mug", _GDS, (95, 107, 81), 118.0, (0.75, 0.15, 0.1, 1), make_mug,
           {"radius": 1.0, "handle": "round", "handle_h": 1.0}, {"radius": (0.9, 1.1), "handle": ["round", "square"], "handle_h": (0.85, 1.05)},
           coacd=_SHELL),
    Family("pitcher_base", "019_pitcher_base", _GDS, (143, 154, 249), 178.0, (0.2, 0.4, 0.85, 1), make_pitcher_base,
           {"radius": 1.0}, {"radius": (0.9, 1.1)}, coacd=_SHELL),
    Family("power_drill", "035_power_drill", _GDS, (188, 190, 60), 895.0, (0.15, 0.2, 0.25, 1), make_power_drill,
           {"grip": 1.0, "battery": 1.0}, {"grip": (0.9, 1.1), "battery": (0.9, 1.1)}),
    Family("scissors", "037_scissors", _GDS, (89, 200, 16), 82.0, (0.1, 0.3, 0.85, 1), make_scissors,
           {"blade": 1.0, "ring": 1.0}, {"blade": (0.85, 1.1), "ring": (0.9, 1.15)}, precut={"grid_mm": 12.0}),
    Family("hammer", "048_hammer", _GDS, (129, 338, 33), 665.0, (0.45, 0.3, 0.2, 1), make_hammer,
           {"handle": 1.0}, {"handle": (0.85, 1.05)}),
    Family("adjustable_wrench", "042_adjustable_wrench", _GDS, (60, 204, 15), 252.0, (0.6, 0.6, 0.65, 1), make_adjustable_wrench,
           {"handle_w": 1.0, "jaw": 1.0}, {"handle_w": (0.9, 1.1), "jaw": (0.8, 1.2)}),
    Family("medium_clamp", "050_medium_clamp", _GDS, (86, 79, 27), 59.0, (0.95, 0.5, 0.1, 1), make_medium_clamp,
           {"length": 1.0}, {"length": (0.9, 1.1)}),
    Family("large_clamp", "051_large_clamp", _GDS, (124, 166, 39), 125.0, (0.95, 0.5, 0.1, 1), make_large_clamp,
           {"length": 1.0}, {"length": (0.9, 1.1)}),
    Family("spatula", "033_spatula", _GDS, (314, 86, 34), 51.5, (0.1, 0.1, 0.1, 1), make_spatula,
           {"handle": 1.0, "blade_w": 1.0}, {"handle": (0.9, 1.05), "blade_w": (0.85, 1.1)}, precut={"grid_mm": 22.0}),
    Family("padlock", "038_padlock", _GDS, (56, 72, 30), 304.0, (0.75, 0.65, 0.2, 1), make_padlock,
           {"body": 1.0, "shackle": 1.0}, {"body": (0.9, 1.1), "shackle": (0.85, 1.1)}),
    Family("tuna_fish_can", "007_tuna_fish_can", _GDS, (87, 87, 34), 171.0, (0.7, 0.72, 0.75, 1), make_tuna_can,
           {"height": 1.0}, {"height": (0.85, 1.2)}),
    Family("sugar_box", "004_sugar_box", _GDS, (49, 95, 178), 514.0, (0.95, 0.9, 0.6, 1), make_sugar_box,
           {"thin": 1.0, "wide": 1.0}, {"thin": (0.9, 1.1), "wide": (0.9, 1.1)}),
    Family("pudding_box", "008_pudding_box", _GDS, (41, 92, 115), 187.0, (0.55, 0.35, 0.2, 1), make_pudding_box,
           {"thin": 1.0, "wide": 1.0}, {"thin": (0.9, 1.1), "wide": (0.9, 1.1)}),
    Family("gelatin_box", "009_gelatin_box", _GDS, (31, 75, 91), 97.0, (0.85, 0.2, 0.3, 1), make_gelatin_box,
           {"thin": 1.0, "wide": 1.0}, {"thin": (0.9, 1.1), "wide": (0.9, 1.1)}),
    Family("banana", "011_banana", _GDS, (38, 70, 199), 66.0, (0.98, 0.85, 0.2, 1), make_banana,
           {"thick": 1.0, "curve": 1.0}, {"thick": (0.9, 1.1), "curve": (0.85, 1.3)}),
    Family("sponge", "026_sponge", _GDS, (20, 81, 112), 6.2, (0.3, 0.75, 0.3, 1), make_sponge,
           {"thick": 1.0, "wide": 1.0}, {"thick": (0.85, 1.15), "wide": (0.9, 1.1)}, friction=1.0),
    Family("bowl", "024_bowl", _GDS, (162, 162, 55), 147.0, (0.85, 0.25, 0.2, 1), make_bowl,
           {"radius": 1.0, "depth": 1.0}, {"radius": (0.9, 1.05), "depth": (0.9, 1.1)}, coacd=_SHELL),
    Family("tomato_soup_can", "005_tomato_soup_can", _GDS, (69, 69, 103), 349.0, (0.8, 0.1, 0.1, 1), make_tomato_soup_can,
           {"height": 1.0}, {"height": (0.9, 1.1)}),
    # ---- large
    Family("master_chef_can", "002_master_chef_can", _L, (103, 103, 142), 414.0, (0.2, 0.35, 0.75, 1), make_master_chef_can,
           {"height": 1.0}, {"height": (0.9, 1.1)}),
    Family("cracker_box", "003_cracker_box", _L, (72, 164, 217), 411.0, (0.85, 0.15, 0.1, 1), make_cracker_box,
           {"thin": 1.0, "wide": 1.0}, {"thin": (0.9, 1.1), "wide": (0.9, 1.1)}),
    Family("potted_meat_can", "010_potted_meat_can", _L, (59, 84, 104), 370.0, (0.2, 0.35, 0.7, 1), make_potted_meat_can,
           {"thin": 1.0}, {"thin": (0.9, 1.1)}),
    Family("apple", "013_apple", _L, (72, 76, 76), 68.0, (0.8, 0.1, 0.1, 1), make_apple,
           {"size": 1.0}, {"size": (0.9, 1.1)}),
    Family("foam_brick", "061_foam_brick", _L, (52, 53, 78), 28.0, (0.85, 0.2, 0.15, 1), make_foam_brick,
           {"wide": 1.0}, {"wide": (0.95, 1.05)}, friction=1.0),
    Family("rubiks_cube", "077_rubiks_cube", _L, (58, 59, 60), 94.0, (0.2, 0.6, 0.2, 1), make_rubiks_cube,
           {"size": 1.0}, {"size": (0.95, 1.05)}),
    Family("baseball", "055_baseball", _L, (74, 74, 74), 148.0, (0.95, 0.95, 0.9, 1), make_baseball, {}, {}),
    Family("tennis_ball", "056_tennis_ball", _L, (68, 68, 68), 58.0, (0.8, 0.95, 0.2, 1), make_tennis_ball, {}, {}, friction=0.9),
    Family("golf_ball", "058_golf_ball", _L, (43, 43, 43), 46.0, (0.98, 0.98, 0.98, 1), make_golf_ball, {}, {}),
    Family("cup", "065-a_cups", _L, (59, 59, 63), 13.0, (0.95, 0.6, 0.1, 1), make_cup,
           {"height": 1.0}, {"height": (0.85, 1.2)}, coacd=_SHELL),
    Family("wood_block", "036_wood_block", _L, (93, 94, 210), 729.0, (0.8, 0.65, 0.4, 1), make_wood_block,
           {"thin": 1.0, "wide": 1.0}, {"thin": (0.9, 1.1), "wide": (0.9, 1.1)}),
)

FAMILY_BY_NAME: dict[str, Family] = {f.name: f for f in FAMILIES}
