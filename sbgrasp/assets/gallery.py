"""Contact sheet of the object library: every object rendered offscreen in one PNG.

Rendering goes through a :class:`sbgrasp.sim.world.World` (PyBullet's
TinyRenderer, no GPU or display needed); the tiles are laid out on a grid and
labelled with the object's name, scale class and split using Pillow.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

_CLASS_COLOURS = {"GSS": (40, 110, 220), "GDS": (230, 120, 20), "large": (60, 160, 60)}


def _look_at(pb, target, extent_m: float, size: int):
    dist = 1.1 * extent_m / (2.0 * math.tan(math.radians(40.0) / 2.0)) + 0.01
    view = pb.computeViewMatrixFromYawPitchRoll(
        cameraTargetPosition=list(target), distance=dist, yaw=35.0, pitch=-35.0, roll=0.0, upAxisIndex=2
    )
    proj = pb.computeProjectionMatrixFOV(fov=40.0, aspect=1.0, nearVal=max(0.005, dist / 20), farVal=dist * 4 + 1.0)
    return view, proj


def _lowest_z(obj_path) -> float:
    """How far the mesh reaches below its origin (0 if it does not)."""
    from sbgrasp.assets.meshes import obj_vertices

    z = obj_vertices(obj_path)[:, 2]
    return -min(0.0, float(z.min())) if len(z) else 0.0


def render_tile(world, body_id: int, size: int = 192) -> np.ndarray:
    """RGB image (size x size x 3, uint8) of one body, framed by its AABB."""
    pb = world.pb
    lo, hi = pb.getAABB(body_id)
    lo, hi = np.asarray(lo), np.asarray(hi)
    centre = (lo + hi) / 2
    extent = float(np.linalg.norm(hi - lo))
    view, proj = _look_at(pb, centre, extent, size)
    _, _, rgba, _, _ = pb.getCameraImage(
        size, size, view, proj,
        renderer=pb.ER_TINY_RENDERER,
        lightDirection=[0.4, -0.6, 1.0],
        lightAmbientCoeff=0.55, lightDiffuseCoeff=0.55, lightSpecularCoeff=0.05,
        shadow=0,
    )
    img = np.asarray(rgba, dtype=np.uint8).reshape(size, size, 4)[:, :, :3]
    return img


def _label(draw, xy, lines: Sequence[tuple[str, tuple[int, int, int]]], font):
    x, y = xy
    for text, colour in lines:
        draw.text((x, y), text, fill=colour, font=font)
        y += 13


def make_sheet(tiles: list[np.ndarray], labels: list[list[tuple[str, tuple]]], cols: int, title: str = ""):
    from PIL import Image, ImageDraw, ImageFont

    size = tiles[0].shape[0] if tiles else 192
    label_h = 30
    rows = max(1, math.ceil(len(tiles) / cols))
    top = 28 if title else 0
    sheet = Image.new("RGB", (cols * size, top + rows * (size + label_h)), (255, 255, 255))
    draw = ImageDraw.Draw(sheet)
    try:
        font = ImageFont.load_default(size=12)
    except TypeError:  # Pillow < 10.1
        font = ImageFont.load_default()
    if title:
        draw.text((8, 6), title, fill=(0, 0, 0), font=font)
    for i, (tile, lab) in enumerate(zip(tiles, labels)):
        r, c = divmod(i, cols)
        x0, y0 = c * size, top + r * (size + label_h)
        sheet.paste(Image.fromarray(tile), (x0, y0))
        _label(draw, (x0 + 4, y0 + size + 1), lab, font)
        draw.rectangle([x0, y0, x0 + size - 1, y0 + size + label_h - 1], outline=(210, 210, 210))
    return sheet


def render_gallery(out_path: str | Path, objects: Iterable | None = None, cols: int = 10, tile_px: int = 192,
                   progress: bool = False) -> Path:
    """Render every object (catalogue ``ObjectInfo`` list; default: whole catalogue) into ``out_path``.

    Each object stands on a plane in its modelling orientation, viewed from
    above at 35 degrees; the label gives name, scale class, split and box.
    """
    from sbgrasp.catalogue import load_catalogue
    from sbgrasp.sim.world import World

    objs = list(objects) if objects is not None else list(load_catalogue())
    if not objs:
        raise ValueError("no objects to render")
    tiles, labels = [], []
    world = World()
    try:
        pb = world.pb
        plane_col = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=[1, 1, 0.0005])
        plane_vis = pb.createVisualShape(pb.GEOM_BOX, halfExtents=[1, 1, 0.0005], rgbaColor=[0.93, 0.93, 0.9, 1])
        for k, info in enumerate(objs):
            world.reset()
            pb.createMultiBody(0, plane_col, plane_vis, basePosition=[0, 0, -0.0005])
            # shown in its modelling orientation (bottles upright, tools lying flat), standing on the plane
            quat = [0, 0, 0, 1]
            z = _lowest_z(info.visual_mesh_path)
            body = world.load_urdf(info.urdf_path, (0, 0, z), quat)
            tiles.append(render_tile(world, body, tile_px))
            colour = _CLASS_COLOURS.get(info.scale_class, (80, 80, 80))
            dims = "x".join(f"{v * 1000:.0f}" for v in info.bbox_m)
            labels.append([(info.name[:28], (0, 0, 0)), (f"{info.scale_class} {info.split} {dims}mm", colour)])
            if progress:
                print(f"  [{k + 1}/{len(objs)}] {info.name}", flush=True)
    finally:
        world.close()
    title = f"sbgrasp object library: {len(objs)} objects (blue GSS, orange GDS, green large)"
    sheet = make_sheet(tiles, labels, cols, title)
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    sheet.save(out_path, optimize=True)
    return out_path
