"""Which renderer a :class:`~sbgrasp.sim.world.World` draws with: the EGL plugin or TinyRenderer.

The one process-wide state of the simulator lives here: the EGL plugin's. PyBullet
routes every render of a client through the EGL plugin once it is loaded, and the
plugin only sees bodies created after it, so :func:`prepare_renderer` decides once
per World ("auto": EGL if the World is still empty and the plugin loads, else
TinyRenderer; ``SBGRASP_DISABLE_EGL=1`` skips EGL). The EGL plugin (hardware OpenGL,
Mesa llvmpipe on CPU-only machines) samples pixel centres exactly; the camera model
(:mod:`sbgrasp.sim.camera`) compensates TinyRenderer's half-pixel offset, so both give
the same image geometry.
"""

from __future__ import annotations

import importlib.util
import os
import weakref
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # pragma: no cover
    from sbgrasp.sim.world import World

RENDERERS = ("auto", "egl", "tiny")


# Two PyBullet facts (checked with pybullet 3.2.x, see tests/test_camera.py):
# * once the eglRenderer plugin is loaded into a client, *every* getCameraImage of
#   that client goes through it (ER_TINY_RENDERER gives the identical EGL image),
#   and without it ER_BULLET_HARDWARE_OPENGL silently falls back to TinyRenderer
#   in DIRECT mode; so the renderer is a property of the World, not of a camera;
# * the plugin only sees bodies created after it was loaded (earlier ones render
#   as empty background), and it survives resetSimulation;
# * the plugin keeps process-wide state: two live clients with it loaded in one
#   process corrupt each other's images (and closing one can crash the other),
#   while one EGL World at a time (sequentially, or beside TinyRenderer Worlds)
#   works.
# Hence the renderer is decided once per World, by the first Camera (or an early
# prepare_renderer call), and never changes afterwards; EGL is only loaded while
# the World holds no bodies and no other live World of this process uses EGL.


@dataclass(frozen=True)
class RendererState:
    """What a World renders with: ``name`` "egl" | "tiny" | "opengl" (GUI), the plugin id, and why."""

    name: str
    plugin_id: int = -1
    reason: str = ""


# The decision lives on the World itself (``world.renderer_state``). The one
# process-wide fact kept here is which live Worlds hold the EGL plugin, because the
# plugin's own state is process-wide (weak references: an entry goes with its World).
_EGL_WORLDS: "weakref.WeakSet[World]" = weakref.WeakSet()


def _egl_plugin_path() -> str | None:
    try:
        spec = importlib.util.find_spec("eglRenderer")
    except (ImportError, ValueError):
        return None
    return spec.origin if spec is not None and spec.origin else None


def renderer_state(world: "World") -> RendererState | None:
    """The World's renderer decision, or None if no camera / prepare_renderer has decided it yet."""
    return getattr(world, "renderer_state", None)


def _is_connected(world: "World") -> bool:
    try:
        return getattr(world.pb, "_client", 0) >= 0 and bool(world.pb.isConnected())
    except Exception:
        return False


def _live_egl_world(exclude: "World") -> "World | None":
    for other in list(_EGL_WORLDS):
        if other is not exclude and _is_connected(other):
            return other
    return None


def _decide(world: "World", requested: str) -> RendererState:
    if getattr(world, "gui", False):
        return RendererState("opengl", reason="GUI client renders with its own OpenGL context")
    if requested == "tiny":
        return RendererState("tiny", reason="requested")
    if os.environ.get("SBGRASP_DISABLE_EGL", "") not in ("", "0"):
        return RendererState("tiny", reason="SBGRASP_DISABLE_EGL is set")
    n_bodies = world.pb.getNumBodies()
    if n_bodies > 0:
        return RendererState(
            "tiny",
            reason=f"the World already holds {n_bodies} bodies and the EGL plugin only renders bodies "
            "created after it is loaded; create the Camera (or call prepare_renderer(world)) "
            "before loading bodies",
        )
    if _live_egl_world(world) is not None:
        return RendererState(
            "tiny",
            reason="another live World in this process already uses the EGL plugin, whose state is "
            "process-wide (one EGL World per process; close it first or use one process per World)",
        )
    path = _egl_plugin_path()
    if path is None:
        return RendererState("tiny", reason="pybullet's eglRenderer plugin module was not found")
    from sbgrasp.sim.world import quiet_native_output  # the World's module: pybullet is loaded by now

    try:
        with quiet_native_output():
            pid = int(world.pb.loadPlugin(path, "_eglRendererPlugin"))
    except Exception as exc:  # pybullet.error or a broken plugin
        return RendererState("tiny", reason=f"loading the eglRenderer plugin raised {exc!r}")
    if pid < 0:
        return RendererState("tiny", reason="the eglRenderer plugin failed to load (no EGL / libGL?)")
    # the plugin's shadow map depends on what was rendered before: frames must not
    world.pb.configureDebugVisualizer(world.pb.COV_ENABLE_SHADOWS, 0)
    return RendererState("egl", plugin_id=pid, reason="eglRenderer plugin loaded")


def prepare_renderer(world: "World", renderer: str = "auto") -> str:
    """Decide (once) what ``world`` renders with and return it: "egl", "tiny" or "opengl" (GUI).

    Call it right after creating the World, before loading bodies, to get EGL:
    "auto" loads the EGL plugin when the World is still empty (and the plugin
    works), else falls back to TinyRenderer; "egl" raises ``RuntimeError``
    instead of falling back; "tiny" never loads EGL. A World that already decided
    keeps its decision ("auto" accepts either; "egl"/"tiny" raise on a mismatch,
    because PyBullet cannot mix the two in one client). The plugin is loaded at
    most once per World. ``SBGRASP_DISABLE_EGL=1`` turns EGL off.
    """
    if renderer not in RENDERERS:
        raise ValueError(f"renderer must be one of {RENDERERS}, got {renderer!r}")
    state = renderer_state(world)
    if state is None:
        state = _decide(world, renderer)
        if renderer == "egl" and state.name == "tiny":
            raise RuntimeError(f"EGL renderer requested but unavailable: {state.reason}")
        world.renderer_state = state
        if state.name == "egl":
            _EGL_WORLDS.add(world)
    if state.name == "opengl":  # GUI: both renderers exist
        return "tiny" if renderer == "tiny" else "opengl"
    if renderer == "egl" and state.name != "egl":
        raise RuntimeError(f"EGL renderer requested but this World renders with TinyRenderer: {state.reason}")
    if renderer == "tiny" and state.name != "tiny":
        raise RuntimeError(
            "renderer 'tiny' requested but this World has the EGL plugin loaded, which PyBullet then "
            "uses for every render; use renderer='auto' or a separate World"
        )
    return state.name


def ensure_egl(world: "World") -> bool:
    """``prepare_renderer(world, "auto")`` and report whether the World renders with EGL."""
    return prepare_renderer(world, "auto") in ("egl", "opengl")
