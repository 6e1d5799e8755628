"""Primitive test objects (cubes, rods, bars, cans...) as a Catalogue: quick sanity objects for tests
and benchmarks that must not depend on the procedurally built library. Written into a folder you choose."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

from sbgrasp.catalogue import Catalogue, ObjectInfo, StablePose


def _object(folder: Path, name: str, mesh: trimesh.Trimesh, mass: float, scale_class: str) -> ObjectInfo:
    d = folder / name
    d.mkdir(parents=True, exist_ok=True)
    mesh.export(d / "visual.obj")
    inertia = mesh.moment_inertia * (mass / mesh.mass)
    (d / "model.urdf").write_text(
        f'<?xml version="1.0"?><robot name="{name}"><link name="base"><contact>'
        '<lateral_friction value="0.8"/><rolling_friction value="0.0001"/><spinning_friction value="0.001"/>'
        f'</contact><inertial><origin xyz="0 0 0"/><mass value="{mass}"/><inertia ixx="{inertia[0, 0]}" ixy="0" '
        f'ixz="0" iyy="{inertia[1, 1]}" iyz="0" izz="{inertia[2, 2]}"/></inertial><visual><geometry>'
        '<mesh filename="visual.obj"/></geometry></visual><collision><geometry><mesh filename="visual.obj"/>'
        '</geometry></collision></link></robot>')
    poses = []
    for R in (np.eye(3), Rotation.from_euler("x", 90, degrees=True).as_matrix(),
              Rotation.from_euler("y", 90, degrees=True).as_matrix()):
        z = float((np.abs(R) @ mesh.extents)[2] / 2)
        poses.append(StablePose(tuple(Rotation.from_matrix(R).as_quat()), z, 1 / 3))
    return ObjectInfo(name, name, "", scale_class, "seen", tuple(float(e) for e in mesh.extents), mass,
                      float(mesh.volume), 0.8, d / "model.urdf", d / "visual.obj", d / "visual.obj", tuple(poses))


def primitive_catalogue(folder: Path) -> Catalogue:
    folder = Path(folder)
    return Catalogue([
        _object(folder, "cube17", trimesh.creation.box([0.017] * 3), 0.005, "GSS"),
        _object(folder, "rod8", trimesh.creation.cylinder(0.004, 0.10, sections=16), 0.005, "GSS"),
        _object(folder, "marker20", trimesh.creation.cylinder(0.010, 0.12, sections=24), 0.016, "GSS"),
        _object(folder, "bar", trimesh.creation.box([0.12, 0.02, 0.012]), 0.03, "GSS"),
        _object(folder, "thin_handle", trimesh.creation.box([0.15, 0.012, 0.006]), 0.02, "GSS"),
        _object(folder, "can", trimesh.creation.cylinder(0.034, 0.10, sections=32), 0.35, "GDS"),
        _object(folder, "box", trimesh.creation.box([0.05, 0.09, 0.15]), 0.4, "GDS"),
        _object(folder, "block", trimesh.creation.box([0.05, 0.05, 0.05]), 0.1, "GDS"),
    ])
