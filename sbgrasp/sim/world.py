"""The one thin wrapper that owns a PyBullet client.

Every simulator call in sbgrasp goes through a :class:`World`; nothing keeps
global simulator state, so several worlds can live in one process. All physics
settings live in :class:`PhysicsConfig`, which is saved with every result.
"""

from __future__ import annotations

import contextlib
import time
import dataclasses
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

def _flush_c_stdio() -> None:
    """``fflush(NULL)``: write out what C code printed into its stdio buffers (best effort)."""
    try:
        import ctypes

        ctypes.CDLL(None).fflush(None)
    except (OSError, AttributeError, TypeError):
        pass


@contextlib.contextmanager
def quiet_native_output(fds: tuple[int, ...] = (1, 2)):
    """Silence C-level output on ``fds`` (stdout, stderr) inside the block: PyBullet's import and
    connect banners, the EGL plugin's; best effort. The C library's own buffers are flushed before
    the descriptors are restored, so buffered banner text cannot surface after the block."""
    saved = []
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
    except OSError:
        yield
        return
    try:
        if 1 in fds:
            sys.stdout.flush()
        for fd in fds:
            try:
                saved.append((fd, os.dup(fd)))
                os.dup2(devnull, fd)
            except OSError:
                pass
        yield
    finally:
        _flush_c_stdio()
        for fd, copy in saved:
            try:
                os.dup2(copy, fd)
            finally:
                os.close(copy)
        os.close(devnull)


with quiet_native_output():  # pybullet prints its build time when imported
    import pybullet
from pybullet_utils import bullet_client  # noqa: E402


@dataclass(frozen=True)
class PhysicsConfig:
    """Physics settings (SI units). Saved with every result so runs stay comparable.

    dt_s: simulation time step; solver_iterations: constraint solver iterations per step;
    gravity_m_s2: gravity along world -z; erp / contact_erp: error reduction;
    contact_slop_m: allowed penetration; default_lateral_friction: friction of the
    table and of objects without their own value; restitution of everything;
    min_object_mass_kg: objects (:meth:`World.load_object`) lighter than this are simulated at
    this mass, their inertia scaled alike (0: as built; an 80 N grip on a 1 g part is a stiff
    contact that the solver may resolve by flinging the part); sleep_threshold: objects handed to
    :meth:`World.allow_sleep` are deactivated by PyBullet once their squared velocity (m^2/s^2 and
    rad^2/s^2) has stayed below it for 2 s (PyBullet's fixed timeout), and woken by the first contact
    of a moving body: a sleeping object costs the solver nothing (0: objects never sleep, as in
    results files written before this setting).
    """

    dt_s: float = 1.0 / 1000.0
    solver_iterations: int = 50
    gravity_m_s2: float = 9.81
    erp: float = 0.2
    contact_erp: float = 0.2
    friction_erp: float = 0.2
    contact_slop_m: float = 0.0005
    default_lateral_friction: float = 0.6
    restitution: float = 0.0
    enable_cone_friction: bool = True
    deterministic_overlapping_pairs: bool = True
    min_object_mass_kg: float = 0.0
    sleep_threshold: float = 0.0

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


class World:
    """Owns one PyBullet client (DIRECT by default, GUI on request).

    ``world.pb`` is the client; use it for every call. ``close()`` (or the
    context manager) disconnects. Bodies loaded through :meth:`load_urdf` are
    cached by (path, flags) only when asked, to avoid re-parsing URDFs.
    """

    def __init__(self, physics: PhysicsConfig | None = None, gui: bool = False):
        self.physics = physics or PhysicsConfig()
        self.gui = gui
        with quiet_native_output():  # the connect banner ("argv[0]=")
            self.pb = bullet_client.BulletClient(connection_mode=pybullet.GUI if gui else pybullet.DIRECT)
        self._closed = False
        self.sim_time_s = 0.0
        self.steps = 0
        self.steps_total = 0        # steps over the World's life (reset() does not zero it)
        self.step_wall_s = 0.0      # wall-clock seconds spent inside stepSimulation over the World's life
        self.frames_total = 0       # camera images rendered (sbgrasp.sim.camera.Camera) over the World's life
        self.render_wall_s = 0.0    # wall-clock seconds spent inside getCameraImage for them
        self.step_hooks: list = []  # callables hook(world) run after every step (video recording)
        self.renderer_state = None  # set once by sbgrasp.sim.renderer.prepare_renderer (EGL or TinyRenderer)
        self.apply_physics()

    # ------------------------------------------------------------------ setup
    def apply_physics(self) -> None:
        """Push :attr:`physics` into the client (after reset too)."""
        p = self.physics
        self.pb.setGravity(0.0, 0.0, -p.gravity_m_s2)
        self.pb.setPhysicsEngineParameter(
            fixedTimeStep=p.dt_s,
            numSolverIterations=p.solver_iterations,
            numSubSteps=0,
            erp=p.erp,
            contactERP=p.contact_erp,
            frictionERP=p.friction_erp,
            contactSlop=p.contact_slop_m,
            enableConeFriction=int(p.enable_cone_friction),
            deterministicOverlappingPairs=int(p.deterministic_overlapping_pairs),
        )

    def reset(self) -> None:
        """Remove every body and restore the physics settings."""
        self.pb.resetSimulation()
        self.apply_physics()
        self.sim_time_s = 0.0
        self.steps = 0

    # ------------------------------------------------------------------ bodies
    def load_urdf(
        self,
        path: str | Path,
        position=(0.0, 0.0, 0.0),
        orientation_xyzw=(0.0, 0.0, 0.0, 1.0),
        *,
        fixed_base: bool = False,
        flags: int = 0,
        global_scaling: float = 1.0,
    ) -> int:
        """Load a URDF and return its body id; raises FileNotFoundError with the path when missing."""
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"URDF not found: {path}")
        try:
            return self.pb.loadURDF(
                str(path),
                basePosition=list(position),
                baseOrientation=list(orientation_xyzw),
                useFixedBase=fixed_base,
                flags=flags,
                globalScaling=global_scaling,
            )
        except pybullet.error as exc:
            raise RuntimeError(f"PyBullet could not load {path}: {exc}") from exc

    def load_object(self, path: str | Path, position=(0.0, 0.0, 0.0), orientation_xyzw=(0.0, 0.0, 0.0, 1.0)) -> int:
        """Load a graspable object's URDF (:meth:`load_urdf`), raised to ``physics.min_object_mass_kg``
        when lighter (base link; inertia scaled by the same factor, centre of mass kept)."""
        body = self.load_urdf(path, position, orientation_xyzw)
        floor = float(self.physics.min_object_mass_kg)
        if floor > 0:
            mass, _, inertia = self.pb.getDynamicsInfo(body, -1)[:3]
            if 0 < mass < floor:
                k = floor / mass
                self.pb.changeDynamics(body, -1, mass=floor, localInertiaDiagonal=[k * float(v) for v in inertia])
        return body

    def allow_sleep(self, body_ids) -> None:
        """Let the bodies sleep once at rest (``physics.sleep_threshold``; nothing when it is 0)."""
        thr = float(self.physics.sleep_threshold)
        if thr <= 0:
            return
        for b in body_ids:
            self.pb.changeDynamics(b, -1, activationState=self.pb.ACTIVATION_STATE_ENABLE_SLEEPING,
                                   sleepThreshold=thr)

    def remove_body(self, body_id: int) -> None:
        self.pb.removeBody(body_id)

    def body_pose(self, body_id: int) -> tuple[np.ndarray, np.ndarray]:
        """(position [m], quaternion xyzw) of a body's base *link frame* (the URDF / mesh frame) in the world.

        PyBullet reports the base's centre-of-mass frame; this undoes the URDF inertial offset, so the
        pose can be fed back to ``load_urdf`` and places the mesh where it is.
        """
        pos, orn = self.pb.getBasePositionAndOrientation(body_id)
        info = self.pb.getDynamicsInfo(body_id, -1)
        local_pos, local_orn = info[3], info[4]
        if np.allclose(local_pos, 0.0) and np.allclose(local_orn, (0.0, 0.0, 0.0, 1.0)):
            return np.asarray(pos), np.asarray(orn)
        inv_pos, inv_orn = self.pb.invertTransform(local_pos, local_orn)
        p, q = self.pb.multiplyTransforms(pos, orn, inv_pos, inv_orn)
        return np.asarray(p), np.asarray(q)

    def body_com_position(self, body_id: int) -> np.ndarray:
        """Centre of mass of a body's base in the world frame (m)."""
        return np.asarray(self.pb.getBasePositionAndOrientation(body_id)[0])

    def body_pose_matrix(self, body_id: int) -> np.ndarray:
        """4x4 world pose of a body's base link frame (the URDF / mesh frame)."""
        pos, orn = self.body_pose(body_id)
        return pose_matrix(pos, orn, self.pb)

    # ------------------------------------------------------------------ stepping
    def step(self, n: int = 1) -> None:
        """Advance the simulation ``n`` steps of ``physics.dt_s`` (``step_wall_s`` counts the time
        spent inside the engine, ``steps_total`` the steps: the floor benchmark reads both)."""
        step = self.pb.stepSimulation
        clock = time.perf_counter
        if not self.step_hooks:
            t0 = clock()
            for _ in range(n):
                step()
            self.step_wall_s += clock() - t0
            self.steps += n
            self.steps_total += n
            self.sim_time_s += n * self.physics.dt_s
            return
        for _ in range(n):
            t0 = clock()
            step()
            self.step_wall_s += clock() - t0
            self.steps += 1
            self.steps_total += 1
            self.sim_time_s += self.physics.dt_s
            for hook in self.step_hooks:
                hook(self)

    def steps_for(self, seconds: float) -> int:
        """Number of steps that cover ``seconds`` of simulated time (at least 1)."""
        return max(1, int(round(seconds / self.physics.dt_s)))

    def settle(
        self,
        body_ids: list[int],
        *,
        max_time_s: float = 3.0,
        lin_tol_m_s: float = 0.005,
        ang_tol_rad_s: float = 0.05,
        check_every_s: float = 0.05,
        min_time_s: float = 0.1,
    ) -> float:
        """Step until every body in ``body_ids`` is still (or ``max_time_s``); return simulated time used."""
        used = 0.0
        chunk = self.steps_for(check_every_s)
        while used < max_time_s:
            self.step(chunk)
            used += chunk * self.physics.dt_s
            if used < min_time_s:
                continue
            if all(self.is_still(b, lin_tol_m_s, ang_tol_rad_s) for b in body_ids):
                break
        return used

    def is_still(self, body_id: int, lin_tol_m_s: float = 0.005, ang_tol_rad_s: float = 0.05) -> bool:
        lin, ang = self.pb.getBaseVelocity(body_id)
        return float(np.linalg.norm(lin)) < lin_tol_m_s and float(np.linalg.norm(ang)) < ang_tol_rad_s

    # ------------------------------------------------------------------ lifetime
    def close(self) -> None:
        if not self._closed:
            try:
                with quiet_native_output():  # the EGL plugin's "Destroy EGL OpenGL window."
                    self.pb.disconnect()
            except pybullet.error:
                pass
            self._closed = True

    def __enter__(self) -> "World":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self):  # pragma: no cover - best effort
        try:
            self.close()
        except Exception:
            pass


def pose_matrix(position, orientation_xyzw, pb=pybullet) -> np.ndarray:
    """4x4 transform from a position and an xyzw quaternion."""
    T = np.eye(4)
    T[:3, :3] = np.asarray(pb.getMatrixFromQuaternion(orientation_xyzw)).reshape(3, 3)
    T[:3, 3] = position
    return T


def matrix_to_pos_quat(T: np.ndarray) -> tuple[list[float], list[float]]:
    """(position, quaternion xyzw) lists from a 4x4 transform (pure numpy)."""
    from scipy.spatial.transform import Rotation

    T = np.asarray(T, dtype=np.float64)
    return list(T[:3, 3]), list(Rotation.from_matrix(T[:3, :3]).as_quat())
