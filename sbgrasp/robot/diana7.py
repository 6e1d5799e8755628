"""Diana-7 arm and parallel-jaw gripper: the modified-DH model, numpy kinematics, URDF writer.

Frames follow Craig's modified DH convention: joint i frame =
Rx(alpha_{i-1}) Tx(a_{i-1}) Rz(theta_i + offset_i) Tz(d_i). Lengths in metres,
angles in radians. Frame 0 is the robot base (z up); frame 7 is the flange
(its z axis points back into the wrist: the tool side is -z, so at q = 0,
with the arm straight up, z points down and the tool up).

The gripper frame is the GraspNet grasp frame: x = approach (= flange -z),
y = closing direction, z = x cross y. The ``tcp`` link sits on the gripper x axis
``TCP_FROM_FLANGE_M`` past the flange, 0.02 m behind the fingertips, i.e. it is
the grasp frame of a grasp with depth 0.02 m. A grasp with depth d puts the tcp
at ``translation + (d - 0.02) * approach`` (see :func:`tcp_target_from_grasp`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

# --------------------------------------------------------------------------- MDH table
# alpha_{i-1}, a_{i-1}, d_i, offset_i, lower, upper, max velocity, effort, link mass
MDH = np.array(
    [
        [np.pi, 0.0, -0.2856, 0.0],
        [np.pi / 2, 0.0, 0.0, 0.0],
        [-np.pi / 2, 0.0, -0.4586, 0.0],
        [np.pi / 2, 0.065, 0.0, 0.0],
        [-np.pi / 2, -0.0528, -0.4554, 0.0],
        [-np.pi / 2, -0.0122, 0.0, np.pi],
        [-np.pi / 2, 0.087, -0.1169, 0.0],
    ]
)
JOINT_LOWER = np.array([-3.1241, -1.5708, -3.1241, 0.0, -3.1241, -3.1241, -3.1241])
JOINT_UPPER = np.array([3.1241, 1.5708, 3.1241, 3.0543, 3.1241, 3.1241, 3.1241])
JOINT_MAX_VEL = np.array([2.618, 2.618, 2.618, 2.618, 2.618, 2.618, 3.142])
JOINT_EFFORT = np.array([235.0, 235.0, 111.0, 111.0, 54.0, 54.0, 54.0])
LINK_MASS = np.array([5.300, 3.246, 5.232, 1.940, 2.679, 2.857, 0.576])
BASE_MASS_KG = 5.0
JOINT_NAMES = tuple(f"joint{i}" for i in range(1, 8))
NUM_JOINTS = 7

# --------------------------------------------------------------------------- gripper figures
FINGER_STROKE_M = 0.05          # each finger travels 0 .. 0.05 m, opening 0 .. 0.10 m
MAX_OPENING_M = 2 * FINGER_STROKE_M
PAD_LENGTH_M = 0.06             # along approach (x)
PAD_THICKNESS_M = 0.01          # along closing (y)
PAD_HEIGHT_M = 0.02             # along z
PALM_DEPTH_M = 0.02
HOUSING_LENGTH_M = 0.09         # flange face to palm face, along approach
FINGERTIP_FROM_FLANGE_M = HOUSING_LENGTH_M + PAD_LENGTH_M + 0.02  # 0.17 m
PALM_FACE_FROM_FLANGE_M = FINGERTIP_FROM_FLANGE_M - PAD_LENGTH_M  # 0.11 m
TCP_DEPTH_M = 0.02              # the tcp is the grasp frame of a depth-0.02 grasp
TCP_FROM_FLANGE_M = FINGERTIP_FROM_FLANGE_M - TCP_DEPTH_M         # 0.15 m
GRIPPER_MASS_KG = 0.9
FINGER_MASS_KG = 0.05
PAD_FRICTION = 1.0

# Rotation of the gripper frame in the flange frame: x_g = -z_f (out of the flange), y_g = y_f, z_g = x_f.
R_FLANGE_GRIPPER = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
T_FLANGE_TCP = np.eye(4)
T_FLANGE_TCP[:3, :3] = R_FLANGE_GRIPPER
T_FLANGE_TCP[:3, 3] = (0.0, 0.0, -TCP_FROM_FLANGE_M)


def _rx(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1.0]])


def _rz(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])


def _trans(x: float, y: float, z: float) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = (x, y, z)
    return T


def joint_origin(i: int) -> np.ndarray:
    """Fixed part of joint i (0-based): Rx(alpha) Tx(a) Tz(d) Rz(offset); the joint rotates about its z."""
    alpha, a, d, offset = MDH[i]
    return _rx(alpha) @ _trans(a, 0.0, 0.0) @ _trans(0.0, 0.0, d) @ _rz(offset)


_JOINT_ORIGINS = np.stack([joint_origin(i) for i in range(NUM_JOINTS)])


def forward_kinematics_all(q: np.ndarray) -> np.ndarray:
    """World-in-base transforms of MDH frames 1..7 for joint vector q (rad); shape (7, 4, 4)."""
    q = np.asarray(q, dtype=np.float64).reshape(NUM_JOINTS)
    frames = np.empty((NUM_JOINTS, 4, 4))
    T = np.eye(4)
    for i in range(NUM_JOINTS):
        c, s = np.cos(q[i]), np.sin(q[i])
        Rz = np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])
        T = T @ _JOINT_ORIGINS[i] @ Rz
        frames[i] = T
    return frames


def flange_pose(q: np.ndarray) -> np.ndarray:
    """4x4 pose of the flange (MDH frame 7) in the base frame."""
    return forward_kinematics_all(q)[-1]


def tcp_pose(q: np.ndarray) -> np.ndarray:
    """4x4 pose of the tcp (grasp frame, depth 0.02) in the base frame."""
    return flange_pose(q) @ T_FLANGE_TCP


def jacobian(q: np.ndarray, T_flange_tool: np.ndarray = T_FLANGE_TCP) -> tuple[np.ndarray, np.ndarray]:
    """Geometric Jacobian (6 x 7, [linear; angular], base frame) of a tool point, and the tool pose."""
    frames = forward_kinematics_all(q)
    T_tool = frames[-1] @ T_flange_tool
    p = T_tool[:3, 3]
    z = frames[:, :3, 2]
    o = frames[:, :3, 3]
    J = np.empty((6, NUM_JOINTS))
    J[:3] = np.cross(z, p - o).T
    J[3:] = z.T
    return J, T_tool


def tcp_target_from_grasp(rotation: np.ndarray, translation: np.ndarray, depth_m: float) -> np.ndarray:
    """World pose the tcp must reach for a GraspNet grasp (rotation, translation, depth) in the world frame."""
    T = np.eye(4)
    T[:3, :3] = rotation
    T[:3, 3] = np.asarray(translation) + (depth_m - TCP_DEPTH_M) * np.asarray(rotation)[:, 0]
    return T


# --------------------------------------------------------------------------- URDF writer
@dataclass
class _Shape:
    kind: str            # "cylinder" | "box" | "sphere"
    size: tuple          # (radius, length) | (x, y, z) | (radius,)
    xyz: tuple
    rpy: tuple


def _rpy_from_matrix(R: np.ndarray) -> tuple[float, float, float]:
    """URDF fixed-axis roll-pitch-yaw (R = Rz(y) Ry(p) Rx(r)) of a rotation matrix, gimbal lock included."""
    R = np.asarray(R, dtype=np.float64)
    pitch = float(np.arctan2(-R[2, 0], np.hypot(R[0, 0], R[1, 0])))
    if np.hypot(R[0, 0], R[1, 0]) > 1e-9:
        roll = float(np.arctan2(R[2, 1], R[2, 2]))
        yaw = float(np.arctan2(R[1, 0], R[0, 0]))
    else:  # gimbal lock: put everything into roll
        yaw = 0.0
        roll = float(np.arctan2(-R[1, 2], R[1, 1]))
    return roll, pitch, yaw


def _cylinder_between(p0: np.ndarray, p1: np.ndarray, radius: float) -> _Shape:
    d = np.asarray(p1, float) - np.asarray(p0, float)
    length = float(np.linalg.norm(d))
    z = d / length
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z], axis=1)
    mid = (np.asarray(p0) + np.asarray(p1)) / 2
    return _Shape("cylinder", (radius, length), tuple(mid), _rpy_from_matrix(R))


def _geometry_xml(s: _Shape) -> str:
    if s.kind == "cylinder":
        g = f'<cylinder radius="{s.size[0]:.6f}" length="{s.size[1]:.6f}"/>'
    elif s.kind == "box":
        g = f'<box size="{s.size[0]:.6f} {s.size[1]:.6f} {s.size[2]:.6f}"/>'
    else:
        g = f'<sphere radius="{s.size[0]:.6f}"/>'
    return (
        f'<origin xyz="{s.xyz[0]:.6f} {s.xyz[1]:.6f} {s.xyz[2]:.6f}" '
        f'rpy="{s.rpy[0]:.6f} {s.rpy[1]:.6f} {s.rpy[2]:.6f}"/><geometry>{g}</geometry>'
    )


def _inertia_cylinder(mass: float, radius: float, length: float) -> tuple[float, float, float]:
    ixx = mass * (3 * radius**2 + length**2) / 12.0
    return ixx, ixx, mass * radius**2 / 2.0


def _link_xml(name: str, shapes: list[_Shape], mass: float, com=(0, 0, 0), inertia=None,
              color="0.85 0.85 0.88 1", contact: str = "") -> str:
    if inertia is None:
        inertia = (1e-3, 1e-3, 1e-3)
    parts = [f'  <link name="{name}">']
    parts.append(
        f'    <inertial><origin xyz="{com[0]:.6f} {com[1]:.6f} {com[2]:.6f}" rpy="0 0 0"/>'
        f'<mass value="{mass:.6f}"/><inertia ixx="{inertia[0]:.6g}" ixy="0" ixz="0" '
        f'iyy="{inertia[1]:.6g}" iyz="0" izz="{inertia[2]:.6g}"/></inertial>'
    )
    for s in shapes:
        parts.append(f'    <visual>{_geometry_xml(s)}<material name="{name}_mat"><color rgba="{color}"/></material></visual>')
        parts.append(f"    <collision>{_geometry_xml(s)}</collision>")
    if contact:
        parts.append(f"    {contact}")
    parts.append("  </link>")
    return "\n".join(parts)


def _arm_link_shapes() -> list[list[_Shape]]:
    """Collision/visual primitives for links 1..7 (each in its own MDH frame), from the envelope."""
    frames0 = forward_kinematics_all(np.zeros(NUM_JOINTS))
    # joint-housing radius and length per link (link i rotates with joint i)
    radii = [0.076, 0.076, 0.065, 0.06, 0.0585, 0.0585, 0.045]
    shapes: list[list[_Shape]] = []
    base_top = np.array([0.0, 0.0, 0.186])
    for i in range(NUM_JOINTS):
        T_i = frames0[i]
        inv = np.linalg.inv(T_i)
        to_local = lambda p: (inv @ np.append(p, 1.0))[:3]  # noqa: E731
        r = radii[i]
        link: list[_Shape] = []
        # housing around the joint axis, centred on the joint origin
        link.append(_Shape("cylinder", (r, 2 * r), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)))
        o_i = T_i[:3, 3]
        if i == 0:
            # column from the base top up to the shoulder
            link.append(_cylinder_between(to_local(base_top), to_local(o_i - np.array([0, 0, r * 0.5])), r))
        if i + 1 < NUM_JOINTS:
            o_next = frames0[i + 1][:3, 3]
            # segment to the next joint origin, split into the a (x) and d (z) parts of the MDH step
            alpha, a, d, _ = MDH[i + 1]
            knee = (T_i @ np.array([a, 0.0, 0.0, 1.0]))[:3]
            for p0, p1 in ((o_i, knee), (knee, o_next)):
                if np.linalg.norm(p1 - p0) > 2 * r:
                    # stop short of the next housing so adjacent links do not overlap much
                    dvec = (p1 - p0) / np.linalg.norm(p1 - p0)
                    link.append(_cylinder_between(to_local(p0 + dvec * r), to_local(p1 - dvec * r), r * 0.8))
        else:
            # flange disc: 0.090 m diameter, 0.036 m thick, ending at the flange face
            link.append(_Shape("cylinder", (0.045, 0.036), (0.0, 0.0, 0.018), (0.0, 0.0, 0.0)))
        shapes.append(link)
    return shapes


def build_robot_urdf() -> str:
    """The Diana-7 + gripper URDF text (links base, link1..link7, flange, gripper, fingers, tcp)."""
    out = ['<?xml version="1.0"?>', '<robot name="diana7_gripper">']
    base_shapes = [_Shape("cylinder", (0.0915, 0.186), (0.0, 0.0, 0.093), (0.0, 0.0, 0.0))]
    out.append(_link_xml("base", base_shapes, BASE_MASS_KG, (0, 0, 0.093),
                         _inertia_cylinder(BASE_MASS_KG, 0.0915, 0.186), color="0.3 0.3 0.35 1"))
    link_shapes = _arm_link_shapes()
    parent = "base"
    for i in range(NUM_JOINTS):
        name = f"link{i + 1}"
        m = float(LINK_MASS[i])
        # rough inertia: a cylinder of the housing radius and the link's reach
        length = max(0.1, float(np.max([s.size[1] for s in link_shapes[i] if s.kind == "cylinder"])))
        inertia = _inertia_cylinder(m, 0.06, length)
        color = "0.92 0.92 0.95 1" if i % 2 == 0 else "0.55 0.6 0.7 1"
        out.append(_link_xml(name, link_shapes[i], m, (0, 0, 0), inertia, color=color))
        T = _JOINT_ORIGINS[i]
        xyz = T[:3, 3]
        rpy = _rpy_from_matrix(T[:3, :3])
        out.append(
            f'  <joint name="{JOINT_NAMES[i]}" type="revolute"><parent link="{parent}"/><child link="{name}"/>'
            f'<origin xyz="{xyz[0]:.9f} {xyz[1]:.9f} {xyz[2]:.9f}" rpy="{rpy[0]:.9f} {rpy[1]:.9f} {rpy[2]:.9f}"/>'
            f'<axis xyz="0 0 1"/><limit lower="{JOINT_LOWER[i]}" upper="{JOINT_UPPER[i]}" '
            f'effort="{JOINT_EFFORT[i]}" velocity="{JOINT_MAX_VEL[i]}"/><dynamics damping="0.5" friction="0.0"/></joint>'
        )
        parent = name
    # flange frame coincides with MDH frame 7
    out.append(_link_xml("flange", [], 0.001, inertia=(1e-6, 1e-6, 1e-6)))
    out.append('  <joint name="flange_joint" type="fixed"><parent link="link7"/><child link="flange"/>'
               '<origin xyz="0 0 0" rpy="0 0 0"/></joint>')
    # gripper body in the gripper frame (x = approach): adapter disc, housing, palm
    rpy_g = _rpy_from_matrix(R_FLANGE_GRIPPER)
    housing = [
        _Shape("cylinder", (0.045, 0.03), (0.015, 0.0, 0.0), (0.0, np.pi / 2, 0.0)),
        _Shape("box", (HOUSING_LENGTH_M - 0.03 - PALM_DEPTH_M, 0.10, 0.05),
               ((0.03 + HOUSING_LENGTH_M - PALM_DEPTH_M) / 2, 0.0, 0.0), (0.0, 0.0, 0.0)),
        _Shape("box", (PALM_DEPTH_M, 2 * FINGER_STROKE_M + 2 * PAD_THICKNESS_M + 0.01, 0.04),
               (PALM_FACE_FROM_FLANGE_M - PALM_DEPTH_M / 2, 0.0, 0.0), (0.0, 0.0, 0.0)),
    ]
    out.append(_link_xml("gripper", housing, GRIPPER_MASS_KG, (0.05, 0, 0), (2e-3, 2e-3, 2e-3),
                         color="0.2 0.2 0.22 1"))
    out.append(f'  <joint name="gripper_mount" type="fixed"><parent link="flange"/><child link="gripper"/>'
               f'<origin xyz="0 0 0" rpy="{rpy_g[0]:.9f} {rpy_g[1]:.9f} {rpy_g[2]:.9f}"/></joint>')
    contact = ('<contact><lateral_friction value="%.2f"/><spinning_friction value="0.002"/>'
               '<rolling_friction value="0.0001"/></contact>' % PAD_FRICTION)
    pad_x = PALM_FACE_FROM_FLANGE_M + PAD_LENGTH_M / 2
    for side, sign in (("left", 1.0), ("right", -1.0)):
        pad = [_Shape("box", (PAD_LENGTH_M, PAD_THICKNESS_M, PAD_HEIGHT_M),
                      (0.0, sign * PAD_THICKNESS_M / 2, 0.0), (0.0, 0.0, 0.0))]
        out.append(_link_xml(f"finger_{side}", pad, FINGER_MASS_KG, (0, sign * PAD_THICKNESS_M / 2, 0),
                             (2e-5, 2e-5, 2e-5), color="0.75 0.3 0.2 1", contact=contact))
        out.append(
            f'  <joint name="finger_{side}_joint" type="prismatic"><parent link="gripper"/>'
            f'<child link="finger_{side}"/><origin xyz="{pad_x:.6f} 0 0" rpy="0 0 0"/>'
            f'<axis xyz="0 {sign:.0f} 0"/><limit lower="0" upper="{FINGER_STROKE_M}" effort="200" velocity="0.2"/>'
            f'<dynamics damping="0.0" friction="0.0"/></joint>'
        )
    out.append(_link_xml("tcp", [], 0.001, inertia=(1e-6, 1e-6, 1e-6)))
    out.append(f'  <joint name="tcp_joint" type="fixed"><parent link="gripper"/><child link="tcp"/>'
               f'<origin xyz="{TCP_FROM_FLANGE_M:.6f} 0 0" rpy="0 0 0"/></joint>')
    out.append("</robot>")
    return "\n".join(out) + "\n"


# --------------------------------------------------------------------------- table and bin
TABLE_TOP_Z_M = 0.0
TABLE_SIZE_M = (1.4, 1.4, 0.05)       # x, y, thickness
TABLE_CENTRE_XY_M = (0.45, 0.0)
BIN_CENTRE_XY_M = (0.15, -0.55)
BIN_INNER_M = (0.30, 0.30, 0.12)
BIN_WALL_M = 0.01


def build_table_urdf() -> str:
    sx, sy, sz = TABLE_SIZE_M
    top = _Shape("box", (sx, sy, sz), (0.0, 0.0, -sz / 2), (0.0, 0.0, 0.0))
    link = _link_xml("table", [top], 0.0, color="0.62 0.5 0.38 1",
                     contact='<contact><lateral_friction value="0.6"/><rolling_friction value="0.0001"/>'
                             '<spinning_friction value="0.001"/></contact>')
    return f'<?xml version="1.0"?>\n<robot name="table">\n{link}\n</robot>\n'


def build_bin_urdf() -> str:
    ix, iy, iz = BIN_INNER_M
    w = BIN_WALL_M
    shapes = [
        _Shape("box", (ix + 2 * w, iy + 2 * w, w), (0.0, 0.0, w / 2), (0, 0, 0)),
        _Shape("box", (w, iy + 2 * w, iz), (ix / 2 + w / 2, 0.0, w + iz / 2), (0, 0, 0)),
        _Shape("box", (w, iy + 2 * w, iz), (-ix / 2 - w / 2, 0.0, w + iz / 2), (0, 0, 0)),
        _Shape("box", (ix, w, iz), (0.0, iy / 2 + w / 2, w + iz / 2), (0, 0, 0)),
        _Shape("box", (ix, w, iz), (0.0, -iy / 2 - w / 2, w + iz / 2), (0, 0, 0)),
    ]
    link = _link_xml("bin", shapes, 0.0, color="0.2 0.45 0.7 1")
    return f'<?xml version="1.0"?>\n<robot name="drop_bin">\n{link}\n</robot>\n'


def write_robot_assets(out_dir: Path) -> list[Path]:
    """Write diana7_gripper.urdf, table.urdf and bin.urdf into ``out_dir``; return the paths."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    files = {
        "diana7_gripper.urdf": build_robot_urdf(),
        "table.urdf": build_table_urdf(),
        "bin.urdf": build_bin_urdf(),
    }
    paths = []
    for name, text in files.items():
        p = out_dir / name
        p.write_text(text)
        paths.append(p)
    return paths
