"""The work cell: table, Diana-7 with the gripper, drop bin and the fixed depth camera.

World frame: the robot base at the origin, z up, the table top at z = 0, the
workspace centred 0.5 m in front of the base (+x). The arm parks over the drop
bin (``q_home``), outside the camera's view, between attempts.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from sbgrasp import paths
from sbgrasp.robot import diana7
from sbgrasp.sim import ik
from sbgrasp.sim.arm import Arm, ArmConfig
from sbgrasp.sim.attempt import AttemptConfig
from sbgrasp.sim.camera import Camera, CameraConfig
from sbgrasp.sim.gripper import Gripper, GripperConfig
from sbgrasp.sim.realism import RealismConfig, stereo_parameters
from sbgrasp.sim.renderer import prepare_renderer
from sbgrasp.sim.world import PhysicsConfig, World


def default_physics() -> PhysicsConfig:
    """The physics the harness uses; chosen by measurement (see README, "Physics settings").

    Parts lighter than 5 g (the plastic nut and bolt) are simulated at 5 g: at their built mass
    the 80 N grip flings them off the table (README, "Mass floor"). Objects at rest sleep from the
    first attempt on (PyBullet's own threshold, 0.05; docs/guide/cell.md, "Simulated time per attempt").
    """
    return PhysicsConfig(dt_s=1.0 / 240.0, solver_iterations=150, min_object_mass_kg=0.005, sleep_threshold=0.05)


@dataclass(frozen=True)
class CellConfig:
    """Everything that defines the cell; saved with every result.

    workspace_centre_m / workspace_size_m: the table region (world frame, metres)
    where scenes are built; park_tcp_m: where the tcp waits between attempts
    (over the bin, out of the camera's view); workspace_height_m: the height of the box
    above the table where scene objects can be (what detectors get as the workspace);
    fallen_below_table_m / fallen_outside_margin_m: an object more than this below the table
    top, or more than this outside the workspace in x or y, has left the scene;
    target_match_distance_m: how near the grasp point an object's visible surface must be for
    the object to count as the grasp's target (clutter trials); realism: the realism factors
    (:mod:`sbgrasp.sim.realism`; default the ``ideal`` profile, every factor off).
    """

    physics: PhysicsConfig = field(default_factory=default_physics)
    arm: ArmConfig = field(default_factory=ArmConfig)
    gripper: GripperConfig = field(default_factory=GripperConfig)
    attempt: AttemptConfig = field(default_factory=AttemptConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    workspace_centre_m: tuple = (0.5, 0.0, diana7.TABLE_TOP_Z_M)
    workspace_size_m: tuple = (0.40, 0.40)
    bin_centre_xy_m: tuple = diana7.BIN_CENTRE_XY_M
    park_height_m: float = 0.40
    pad_friction_anchor: bool = True
    workspace_height_m: float = 0.35
    fallen_below_table_m: float = 0.05
    fallen_outside_margin_m: float = 0.10
    target_match_distance_m: float = 0.05
    realism: RealismConfig = field(default_factory=RealismConfig)

    def __post_init__(self):
        if isinstance(self.realism, dict):
            object.__setattr__(self, "realism", RealismConfig.from_dict(self.realism))

    def to_dict(self) -> dict:
        return {
            "physics": self.physics.to_dict(),
            "arm": dataclasses.asdict(self.arm),
            "gripper": dataclasses.asdict(self.gripper),
            "attempt": self.attempt.to_dict(),
            "camera": self.camera.to_dict(),
            "workspace_centre_m": list(self.workspace_centre_m),
            "workspace_size_m": list(self.workspace_size_m),
            "bin_centre_xy_m": list(self.bin_centre_xy_m),
            "park_height_m": self.park_height_m,
            "pad_friction_anchor": self.pad_friction_anchor,
            "workspace_height_m": self.workspace_height_m,
            "fallen_below_table_m": self.fallen_below_table_m,
            "fallen_outside_margin_m": self.fallen_outside_margin_m,
            "target_match_distance_m": self.target_match_distance_m,
            "realism": self.realism.to_dict(),
            "robot": {
                "tcp_from_flange_m": diana7.TCP_FROM_FLANGE_M,
                "tcp_depth_m": diana7.TCP_DEPTH_M,
                "max_opening_m": diana7.MAX_OPENING_M,
                "pad_friction": diana7.PAD_FRICTION,
            },
        }

    @classmethod
    def from_dict(cls, data: dict) -> "CellConfig":
        """From :meth:`to_dict` output; settings missing in older results files take their defaults."""
        later = {k: data[k] for k in ("workspace_height_m", "fallen_below_table_m", "fallen_outside_margin_m",
                                      "target_match_distance_m") if k in data}
        if "realism" in data:
            later["realism"] = RealismConfig.from_dict(data["realism"])
        return cls(
            physics=PhysicsConfig(**data["physics"]),
            arm=ArmConfig(**data["arm"]),
            gripper=GripperConfig(**data["gripper"]),
            attempt=AttemptConfig.from_dict(data["attempt"]),
            camera=CameraConfig.from_dict(data["camera"]),
            workspace_centre_m=tuple(data["workspace_centre_m"]),
            workspace_size_m=tuple(data["workspace_size_m"]),
            bin_centre_xy_m=tuple(data["bin_centre_xy_m"]),
            park_height_m=data["park_height_m"],
            pad_friction_anchor=data["pad_friction_anchor"],
            **later,
        )


def _top_down_rotation(yaw: float = 0.0) -> np.ndarray:
    x = np.array([0.0, 0.0, -1.0])
    y = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    return np.stack([x, y, np.cross(x, y)], axis=1)


class Cell:
    """Loads the static cell once per World; scenes add and remove objects around it."""

    def __init__(self, config: CellConfig | None = None, world: World | None = None, gui: bool = False):
        self.config = config or CellConfig()
        self.world = world or World(self.config.physics, gui=gui)
        self.realism_state = None  # sbgrasp.sim.realism.SceneRealism of the current scene (None: nothing drawn)
        # the renderer must be settled before any body exists (the EGL plugin only draws later bodies)
        prepare_renderer(self.world, self.config.camera.renderer)
        self._load_static()
        bx, by = self.config.bin_centre_xy_m
        self.q_home = self._solve_fixed(np.array([bx, by, diana7.TABLE_TOP_Z_M + self.config.park_height_m]),
                                        np.arctan2(by, bx))
        self.q_bin = self.q_home
        self.reset_robot()
        self._warm_renderer(frames=2)

    def _load_static(self) -> None:
        robots = paths.robots_dir()
        pb = self.world.pb
        self.table_id = self.world.load_urdf(
            paths.require_file(robots / "table.urdf", "table URDF"),
            (diana7.TABLE_CENTRE_XY_M[0], diana7.TABLE_CENTRE_XY_M[1], diana7.TABLE_TOP_Z_M), fixed_base=True)
        bx, by = self.config.bin_centre_xy_m
        self.bin_id = self.world.load_urdf(paths.require_file(robots / "bin.urdf", "bin URDF"),
                                           (bx, by, diana7.TABLE_TOP_Z_M), fixed_base=True)
        self.robot_id = self.world.load_urdf(
            paths.require_file(robots / "diana7_gripper.urdf", "Diana-7 URDF"), (0.0, 0.0, 0.0),
            fixed_base=True, flags=pb.URDF_USE_INERTIA_FROM_FILE)
        self.arm = Arm(self.world, self.robot_id, self.config.arm)
        self.gripper = Gripper(self.world, self.robot_id, self.arm.link_index, self.config.gripper)
        if self.config.pad_friction_anchor:
            for link in self.gripper.pad_links:
                pb.changeDynamics(self.robot_id, link, frictionAnchor=1)
        self.camera = Camera(self.world, self.config.camera)
        self.camera.stereo = stereo_parameters(self.config.realism, self.config.camera.intrinsics.fx)
        self.static_ids = {self.table_id, self.bin_id, self.robot_id}

    def rebuild(self) -> None:
        """Reset the simulation to a freshly loaded cell (bit-identical start for every scene)."""
        self.world.reset()
        self._load_static()
        self.reset_robot()

    def _warm_renderer(self, frames: int = 1) -> None:
        """The EGL plugin's first two images of a client differ in colour from later ones
        (measured): render them here, once per World, so every observation is rendered alike.
        Thumbnails do it as well as full frames, a little faster (the cost is the context's
        first draws, not the pixels); ``tests/test_renderer_warmup.py`` checks the result."""
        if self.camera.renderer == "egl":
            from sbgrasp.sim.world import quiet_native_output

            pb = self.world.pb
            with quiet_native_output():  # the plugin names its GL vendor on its first draws ("ven = Mesa/X.org")
                for _ in range(frames):
                    pb.getCameraImage(16, 9, viewMatrix=self.camera.view_matrix,
                                      projectionMatrix=self.camera.projection_matrix,
                                      renderer=pb.ER_BULLET_HARDWARE_OPENGL, flags=pb.ER_NO_SEGMENTATION_MASK,
                                      shadow=0)

    def _solve_fixed(self, position: np.ndarray, yaw: float) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3] = _top_down_rotation(yaw)
        T[:3, 3] = position
        res = ik.solve_ik(self.arm.T_base_world @ T, seeds=[ik.home_toward(T)])
        if not res.success:
            raise RuntimeError(f"the park pose {position} is out of the arm's reach; move the bin")
        return res.q

    def reset_robot(self) -> None:
        """Park the arm over the bin with the gripper open (instant; only between trials)."""
        self.arm.reset_joints(self.q_home)
        self.gripper.reset_open(diana7.MAX_OPENING_M)

    def workspace_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(min_xy, max_xy) of the workspace on the table, metres, world frame."""
        c = np.asarray(self.config.workspace_centre_m[:2])
        h = np.asarray(self.config.workspace_size_m) / 2
        return c - h, c + h

    def in_bin(self, body_id: int) -> bool:
        pos, _ = self.world.body_pose(body_id)
        bx, by = self.config.bin_centre_xy_m
        ix, iy, iz = diana7.BIN_INNER_M
        return abs(pos[0] - bx) < ix / 2 + 0.02 and abs(pos[1] - by) < iy / 2 + 0.02 and pos[2] < iz + 0.1

    def close(self) -> None:
        self.world.close()
