"""Learned detectors: the trained ``baseline`` and ``full`` (scale balanced) models, as trial-runner detectors.

Registered names (``sbgrasp.detectors.registry``):

- ``baseline``  the enhanced GraspNet-baseline (single-radius crop, plain loss, noisy data);
- ``full``      MsCG + SBL + NcM, plain seeds;
- ``full+fs``   the full model with Foreground Sampling (needs the seg net);
- ``full+obs``  the full model with Object Balanced Sampling (needs the seg net).

Keyword arguments (``load_detector(name, **kw)``): ``collision_detection=True`` (the
table test and the model-free CD; False switches both off), ``weights`` / ``seg_weights``
(paths; default the shipped ``sbgrasp/weights/{variant}_cpu.pt`` and ``seg_cpu.pt``),
``threads`` (torch threads; default: leave torch's setting), ``seed`` (point sampling),
``read`` (``"grid"`` / ``"angle_head"``: how (angle, depth) are read, default from the
checkpoint's training losses, see :func:`sbgrasp.nn.decode.decode_options`), ``min_seeds`` (keep
at least this many seeds, the most probably graspable, when fewer pass
the graspable threshold; default 32), ``all_seeds`` (one grasp per seed, every seed: what
the AP evaluation uses, ``sbgrasp.evaluation.predict``), ``crop_margin_m`` (the margin of the
network-input crop around the foreground, metres; default 0.02 as in training), ``fg_height_m``
(points higher than this above the table are the foreground that places the crop, metres;
default ``FG_HEIGHT_M``), ``upright_power`` (view choice and ranking weighted by
``upright ** p``, upright = -approach z in the world frame; default ``UPRIGHT_POWER`` = 8, 0 = the
network's own), ``fit_width`` (``"center"`` default: opening and grasp point fitted to the points
in the jaws' reach, ``True`` opening only, ``False`` the network's), ``fit_clearance_m`` (the
fit's margin per side past the visible points; default ``FIT_CLEARANCE_M`` = 0.01),
``collision_config`` (a :class:`sbgrasp.nn.collision.CollisionConfig` or a dict of its fields),
``cluster_max_seeds`` / ``cluster_max_votes`` (OBS: the mean shift's seed and vote caps; default
``CLUSTER_MAX_SEEDS`` = 256, or the seg net's ``ms_max_seeds`` if lower, / ``CLUSTER_MAX_VOTES`` = 2048),
``thin_parts`` (default True: parts lower than the table noise lets single points show, below),
``centre_closing`` / ``snap_upright_deg`` / ``top_anchor`` / ``thin_part_precedence`` / ``narrow_way``
(the can steps, below; default on: ``CENTRE_CLOSING`` where ``fit_width="center"``,
``SNAP_UPRIGHT_DEG`` = 10, ``TOP_ANCHOR`` = ``"deep"``, ``THIN_PART_PRECEDENCE``, ``NARROW_WAY``).
``settings()`` returns them all, as the trial runner records them.

**Can steps** (issue 28: on ``isolated_cans`` the networks' grasps closed on off-centre chords,
leaned 6.6 degrees, and sat on the visible side wall below a can's top, so the palm or a finger
landed on it). Each acts on the candidates not on a thin part, before the table test and the CD;
a candidate a step moved that then fails them is tried once more as it was:

- ``snap_upright_deg`` (degrees, 0 = off): a hand within that angle of straight down is made
  straight down with a level closing axis (:func:`snap_upright`);
- ``centre_closing``: the closing line moves across the part (gripper z) to the part's widest
  section, and the jaws are centred and opened on the chord there, measured over the whole stroke
  on a gap-split band (:func:`centre_closing_lines`, which replaces the jaw fit for the grasps it
  measured); a grasp whose widest section leaves less than ``CENTRE_MIN_CLEARANCE_M`` per side of
  the stroke is dropped (needs ``fit_width="center"``);
- ``top_anchor``: after the jaw fit the grasp point moves back along the approach to the top of
  what is between the jaws, the fingertips at most (``"deep"``: exactly) ``MAX_DEPTH_M`` below it
  (:func:`anchor_to_top`);
- ``narrow_way`` (``NARROW_WAY``): after the jaw fit, a straight-down hand opened at
  least ``NARROW_MIN_WIDTH_M`` (or whose part overfills the stroke) turns about the vertical to the
  narrowest way across what is between its jaws, where that is ``NARROW_GAIN_M`` narrower
  (:func:`narrow_way_grasps`; on novel shapes the networks' wide top-down grasps closed along a
  part's long side, and slipped or struck it, where the antipodal sampler closed across it);
- ``thin_part_precedence``: a candidate these steps moved onto a thin part (its grasp point over
  one, seen from above: :func:`over_thin_part`) becomes a thin-part grasp, across the part (on a
  flat key the moved hands otherwise closed along it, 65-82 mm open on a 60 x 25 mm key). It acts
  on moved candidates only: with every other can step off it changes nothing.

**Thin parts** (``thin_parts``; a 3 mm key lying flat): the d435 noise on the table is 1.3 mm,
so most of the key's top lies inside the table band and below the foreground height; the key
was invisible to the crop, the CD and the fit. :func:`thin_part_mask` finds such parts by the
mean height of 6 mm table cells (table cells average 0 +- 0.3 mm); their points join the CD
cloud, and place the network's crop where nothing taller is on the table (a part alone; where
the crop moved by a few millimetres for a thin rim in clutter, it drew other random input points,
which changed the grasps of whole scenes for no reason). A candidate whose grasp point is on a thin part is made from
straight above, closing the narrowest way across the part (:func:`thin_part_grasps`), and the
table test lifts it (fingertips ``TABLE_CLEARANCE_M`` above the table, depth ``MIN_DEPTH_M``)
where it would otherwise drop it.

Preprocessing (matches the training samples of :class:`sbgrasp.data.GraspDataset`): the
depth cloud in the camera frame; the points inside the workspace box that lie more than
``fg_height_m`` above the table (``workspace_min_m[2]``) are the foreground; the network's
input is the cloud cut to the foreground's world-frame box +- 0.02 m (table points inside
it included), sampled to the preset's N points (with replacement if fewer).

Grasps: per kept seed (top view = argmax of view score x ``upright ** upright_power``) one
candidate per depth bin (``nn.decode``); then

-. **thin parts**: a candidate on a thin part comes from straight above, across the part (above);
-. the **can steps** (above): upright snap, then the closing line centred; a hand they moved onto
   a thin part becomes a thin-part grasp (``thin_part_precedence``, after step 0);
0. the **jaw fit** (``fit_width``): opening = span of the points in the jaws' reach + 2 x
   ``fit_clearance_m``, grasp point moved to the middle of the span (``"center"``); then, with
   ``top_anchor``, the grasp point moved back to the top of what the jaws close on;
1. the **table test**: a candidate whose fingers or palm (the box gripper of the labels,
   opened to the grasp's width) reach below the table plane ``z = workspace_min_m[2]``
   (world frame; the box test of the labels' scene collisions) gets a shorter depth, so that
   its lowest point ends ``TABLE_CLEARANCE_M`` above it, when at least ``MIN_DEPTH_M``
   of fingertip then still reaches past the grasp point (thin parts lying flat: the jaws
   close on what stands above the fingertips); otherwise it is dropped, unless it is on a thin
   part: then it keeps ``MIN_DEPTH_M`` and its point moves back along the approach (the lift);
2. the **model-free CD** on the *uncut* workspace cloud (every point in the workspace box,
   so neighbours and fingers beyond the input crop are seen) without the table points
   (those within ``table_band_m`` of the plane, which step 1 handles exactly: noisy table
   points would otherwise reject grasps whose fingertips pass just above it);
3. scores times ``upright ** upright_power``; per seed the best surviving candidate, sorted by
   score. Steps 0-2 run lazily in rank order (each seed's best candidate first, the next only
   where it failed): the same grasps as checking every candidate, with a fraction of the fits.

``last_timing`` holds the seconds of the last call split into ``preprocess`` /
``network`` / ``decode`` / ``cd``; ``last_counts`` the candidate counts after each step.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from sbgrasp.detectors.base import DetectorInput

WEIGHTS_DIR = Path(__file__).resolve().parent.parent / "weights"
MARGIN_M = 0.02
TABLE_BAND_M = 0.004  # points this close to the table plane are the table (d435 noise ~1 mm at 0.6 m)
DEFAULT_MIN_SEEDS = 32
TABLE_CLEARANCE_M = 0.0015  # fingertips at least this far above the table (the antipodal sampler's figure)
FG_HEIGHT_M = 0.01          # foreground: points more than this above the table plane
UPRIGHT_POWER = 8.0         # view choice and ranking weighted by upright ** 8 (upright = -approach_z, world)
FIT_CLEARANCE_M = 0.01      # fit_width: per side, past the visible points (the antipodal sampler's width margin / 2)
CLUSTER_MAX_SEEDS = 256     # OBS mean shift: at most this many seeds (strided votes) ...
CLUSTER_MAX_VOTES = 2048    # ... shifted over at most this many (strided) votes
MIN_DEPTH_M = 0.004         # a depth-shortened grasp keeps at least this much fingertip past its point
THIN_CELL_M = 0.006         # thin parts: table cells this wide (x and y, metres) ...
THIN_HEIGHT_M = 0.002       # ... whose points stand this high above the table on average (d435 noise: table
THIN_MIN_POINTS = 5         #     cells of >= 5 points average 0 +- 0.3 mm, a 3 mm key's top 2.5-3.6 mm) ...
                            # ... and that hold no point above fg_height_m (not the foot of a taller object)
THIN_NEAR_M = 0.003         # a grasp point this close to a thin part's point is a grasp on the thin part
THIN_ANGLES = 12            # thin-part grasps: in-plane angles tried over pi
THIN_ANGLE_TOL_M = 0.002    # ... spans this close to the narrowest count as equal (the candidate's angle wins)
CENTRE_MAX_SHIFT_M = 0.06   # centre_closing: the closing line moves at most this far across (gripper z, metres) ...
CENTRE_STEP_M = 0.002       # ... in steps of this size, to the middle of the offsets ...
CENTRE_TOL_M = 0.003        # ... whose span is within this of the widest (metres) ...
CENTRE_MIN_POINTS = 4       # ... counting offsets whose jaw band holds at least this many points;
CENTRE_MIN_CLEARANCE_M = 0.005  # a widest section that leaves less than this per side of the stroke: rejected
CENTRE_GAP_M = 0.008        # a gap this wide across the closing line ends the part (the sampler's gap_m)
#: the can steps' defaults (chosen on the dev protocols isolated_cans, isolated_gss_108, isolated_shapes
#: and clutter_30; docs/guide/detectors.md#can-steps): the closing line centred on the part's widest
#: section (where the jaw fit is "center"), hands within 10 degrees of straight down made straight
#: down, and the fingertips 4 cm below the top of what the jaws close on
CENTRE_CLOSING = True
SNAP_UPRIGHT_DEG = 10.0
TOP_ANCHOR = "deep"
#: a hand the can steps moved onto a thin part becomes a thin-part grasp (chosen on isolated_thin)
THIN_PART_PRECEDENCE = True
#: narrow_way: a straight-down hand opened at least NARROW_MIN_WIDTH_M (or overfilling the stroke) is
#: turned about the vertical to the narrowest way across what is between its jaws when that is at
#: least NARROW_GAIN_M narrower (chosen on the dev protocols isolated_shapes, isolated_cans,
#: isolated_gss_108, isolated_thin and clutter_30: docs/guide/detectors.md#can-steps)
NARROW_WAY = True
NARROW_MIN_WIDTH_M = 0.07
NARROW_GAIN_M = 0.015
NARROW_UPRIGHT_COS = float(np.cos(np.radians(1.0)))   # straight down: within 1 degree (after the snap)

_MODEL_CACHE: dict = {}


def weights_path(variant: str, preset: str = "cpu") -> Path:
    return WEIGHTS_DIR / f"{variant}_{preset}.pt"


def _load(path, variant: str):
    from sbgrasp.nn.checkpoint import load_checkpoint
    from sbgrasp.nn.models import fuse_for_inference

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no {variant!r} weights at {path}; rebuild them with scripts/train_shipped.sh "
                                "or pass weights=PATH")
    key = (str(path.resolve()), path.stat().st_mtime_ns, variant)
    if key not in _MODEL_CACHE:
        model, meta = load_checkpoint(path, variant=variant)
        _MODEL_CACHE[key] = (fuse_for_inference(model), meta)
    return _MODEL_CACHE[key]


def thin_part_mask(w: np.ndarray, table_z: float, fg_height_m: float, cell_m: float = THIN_CELL_M,
                   height_m: float = THIN_HEIGHT_M, min_points: int = THIN_MIN_POINTS) -> np.ndarray:
    """(n,) bool over in-workspace points ``w`` (world frame, metres, (n, 3)): the points of parts
    lower than ``fg_height_m`` (a key lying flat), found where single points cannot tell them from
    the noisy table: xy cells of ``cell_m`` whose points (>= ``min_points`` of them) average more
    than ``height_m`` above the table plane ``z = table_z`` and none of which is above
    ``fg_height_m`` (the foot of a taller object is not a thin part). Every point of such a cell
    is marked."""
    if len(w) == 0:
        return np.zeros(0, dtype=bool)
    xy = np.floor((w[:, :2] - w[:, :2].min(axis=0)) / cell_m).astype(np.int64)
    ny = int(xy[:, 1].max()) + 1
    cell = xy[:, 0] * ny + xy[:, 1]                  # dense cell index (the workspace box bounds it)
    n_cells = int(cell.max()) + 1
    h = w[:, 2] - table_z
    count = np.bincount(cell, minlength=n_cells)
    total = np.bincount(cell, weights=h, minlength=n_cells)
    tall = np.bincount(cell[h > fg_height_m], minlength=n_cells) > 0
    thin = (count >= min_points) & (total > height_m * np.maximum(count, 1)) & ~tall
    return thin[cell]


def _workspace_masks(inp: DetectorInput, cam: np.ndarray, fg_height_m: float, margin_m: float,
                     thin_parts: bool = True):
    """World-frame cloud, in-workspace mask, the network-input (cut) mask of a camera cloud and
    the thin-part mask (:func:`thin_part_mask`; all False without ``thin_parts``)."""
    T = np.asarray(inp.T_world_cam, dtype=np.float64)
    world = cam @ T[:3, :3].T + T[:3, 3]
    lo = np.asarray(inp.workspace_min_m, dtype=np.float64)
    hi = np.asarray(inp.workspace_max_m, dtype=np.float64)
    x, y, z = world.T   # column by column: np.all(..., axis=1) over (N, 2) is 10x slower
    in_ws = (x >= lo[0]) & (x <= hi[0]) & (y >= lo[1]) & (y <= hi[1]) & (z <= hi[2])
    idx = np.flatnonzero(in_ws)   # every mask below lies inside the workspace box: work on its points
    w = world[idx]

    def full(mask_of_w: np.ndarray) -> np.ndarray:
        out = np.zeros(len(world), dtype=bool)
        out[idx[mask_of_w]] = True
        return out

    thin_w = thin_part_mask(w, float(lo[2]), fg_height_m) if thin_parts else np.zeros(len(w), bool)
    fg = w[:, 2] > lo[2] + fg_height_m
    if not fg.any():  # thin parts place the crop only where nothing taller does: any change of the
        fg = thin_w   # crop redraws the network's random input points, in every scene it touched
    above_floor = w[:, 2] >= lo[2] - margin_m
    if fg.any():
        blo = w[fg].min(axis=0) - margin_m
        bhi = w[fg].max(axis=0) + margin_m
        blo[2] = min(blo[2], lo[2] - margin_m)
        keep = np.ones(len(w), dtype=bool)              # never past the workspace box
        for k in range(3):
            keep &= (w[:, k] >= blo[k]) & (w[:, k] <= bhi[k])
    else:
        keep = above_floor
    return world, full(above_floor), full(keep), full(thin_w)


def _clouds(inp: DetectorInput, fg_height_m: float, margin_m: float, table_band_m: float,
            thin_parts: bool = True):
    """One pass over the depth image: ``(cut (n, 3), collision (m, 3))`` camera-frame clouds, the
    network-input crop and the whole workspace box less the table band, thin parts kept (see the
    module doc)."""
    return _clouds_and_thin(inp, fg_height_m, margin_m, table_band_m, thin_parts)[:2]


def _clouds_and_thin(inp: DetectorInput, fg_height_m: float, margin_m: float, table_band_m: float,
                     thin_parts: bool = True):
    """:func:`_clouds` and the thin parts' points (camera frame, (k, 3))."""
    cam = inp.point_cloud("camera")
    if len(cam) == 0:
        return cam.reshape(0, 3), cam.reshape(0, 3), cam.reshape(0, 3)
    world, in_ws, keep, thin = _workspace_masks(inp, cam, fg_height_m, margin_m, thin_parts)
    above = world[:, 2] > float(inp.workspace_min_m[2]) + table_band_m
    return cam[keep], cam[in_ws & (above | thin)], cam[thin]


def _sample(scene: np.ndarray, num_points: int, rng: np.random.Generator) -> np.ndarray:
    if len(scene) == 0:
        return scene
    return scene[rng.choice(len(scene), num_points, replace=len(scene) < num_points)]


def preprocess(inp: DetectorInput, num_points: int, rng: np.random.Generator, fg_height_m: float = FG_HEIGHT_M,
               margin_m: float = MARGIN_M, thin_parts: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """``(sampled (num_points, 3), cut (n, 3))`` camera-frame clouds of an observation: the
    network input and the cloud it was drawn from (see the module doc)."""
    scene, _ = _clouds(inp, fg_height_m, margin_m, TABLE_BAND_M, thin_parts)
    return _sample(scene, num_points, rng), scene


def collision_cloud(inp: DetectorInput, table_band_m: float = TABLE_BAND_M, thin_parts: bool = True) -> np.ndarray:
    """Camera-frame points of the whole workspace box, less the table band but with the thin
    parts' points (for the model-free CD)."""
    return _clouds(inp, FG_HEIGHT_M, MARGIN_M, table_band_m, thin_parts)[1]


def _world_grasps(grasps: np.ndarray, inp: DetectorInput):
    from sbgrasp.grasp import ROT, TRANS

    g = np.asarray(grasps, dtype=np.float64).reshape(-1, 17)
    T = np.asarray(inp.T_world_cam, dtype=np.float64)
    return g, T[:3, :3][None] @ g[:, ROT].reshape(-1, 3, 3), g[:, TRANS] @ T[:3, :3].T + T[:3, 3]


def table_collisions(grasps: np.ndarray, inp: DetectorInput) -> np.ndarray:
    """(n,) bool: the box gripper of each camera-frame grasp reaches below the table plane."""
    from sbgrasp.geometry.collision import plane_collisions
    from sbgrasp.grasp import DEPTH, WIDTH

    g, R, t = _world_grasps(grasps, inp)
    if len(g) == 0:
        return np.zeros(0, dtype=bool)
    return plane_collisions(R, t, g[:, WIDTH], g[:, DEPTH], (0.0, 0.0, 1.0), float(inp.workspace_min_m[2]))


def fit_above_table(grasps: np.ndarray, inp: DetectorInput, clearance_m: float = TABLE_CLEARANCE_M,
                    min_depth_m: float = MIN_DEPTH_M, lift=False) -> tuple[np.ndarray, np.ndarray]:
    """Shorten the depth of grasps whose gripper reaches below the table so that its lowest point
    ends ``clearance_m`` above it (the jaws then close on the part of a thin object that stands
    above the fingertips, as the antipodal sampler's continuous depth does).

    Returns ``(grasps with adjusted depth (n, 17), ok (n,))``: ``ok`` is False where that would
    leave less than ``min_depth_m`` of fingertip past the grasp point, or where the approach does
    not point downwards (no shift along it raises the gripper). Grasps clear of the table keep
    their depth. With ``lift`` (bool, or (n,) bool: which grasps) a grasp whose point lies too low
    for ``min_depth_m`` (on a part thinner than ``clearance_m + min_depth_m``) keeps ``min_depth_m``
    and its point moves back along the approach instead: the same hand, fingertips ``clearance_m`` above the table,
    closing on what stands above them; whether anything does is the CD's empty test."""
    from sbgrasp.geometry.collision import plane_clearance
    from sbgrasp.grasp import DEPTH, ROT, TRANS, WIDTH

    g, R, t = _world_grasps(grasps, inp)
    g = g.copy()
    if len(g) == 0:
        return g, np.zeros(0, dtype=bool)
    clr = plane_clearance(R, t, g[:, WIDTH], g[:, DEPTH], (0.0, 0.0, 1.0), float(inp.workspace_min_m[2]))
    need = clearance_m - clr                     # how much the gripper must rise (m)
    down = -R[:, 2, 0]                           # downward component of the approach (world)
    low = need > 0
    ok = ~low
    with np.errstate(divide="ignore", invalid="ignore"):
        shift = np.where(down > 0.05, need / down, np.inf)  # a pull-back of s along the approach raises s * down
    new_depth = g[:, DEPTH] - shift
    fix = low & np.isfinite(shift) & (new_depth >= min_depth_m)
    g[fix, DEPTH] = new_depth[fix]
    if np.any(lift):
        raise_ = low & np.isfinite(shift) & (new_depth < min_depth_m) & np.broadcast_to(lift, low.shape)
        back = min_depth_m - new_depth[raise_]                 # metres along -approach
        approach_cam = g[raise_][:, ROT].reshape(-1, 3, 3)[:, :, 0]
        g[raise_, TRANS.start:TRANS.stop] -= approach_cam * back[:, None]
        g[raise_, DEPTH] = min_depth_m
        fix |= raise_
    return g, ok | fix


def on_thin_part(grasps: np.ndarray, thin_cloud: np.ndarray, near_m: float = THIN_NEAR_M) -> np.ndarray:
    """(n,) bool: the grasp point lies within ``near_m`` of a thin part's point (same frame)."""
    from scipy.spatial import cKDTree

    from sbgrasp.grasp import TRANS

    g = np.asarray(grasps, dtype=np.float64).reshape(-1, 17)
    if len(g) == 0 or len(thin_cloud) == 0:
        return np.zeros(len(g), dtype=bool)
    dist, _ = cKDTree(np.asarray(thin_cloud, dtype=np.float64)).query(g[:, TRANS], distance_upper_bound=near_m)
    return np.isfinite(dist)


def over_thin_part(grasps: np.ndarray, inp: DetectorInput, thin_cloud: np.ndarray, fg_height_m: float = FG_HEIGHT_M,
                   near_m: float = THIN_NEAR_M) -> np.ndarray:
    """(n,) bool: camera-frame grasps (n, 17) whose grasp point lies, seen from above, within ``near_m``
    of a thin part's point (``thin_cloud``, camera frame) and lower than ``fg_height_m`` above the
    table: a hand the can steps moved onto a thin part (its grasp point then sits a few millimetres
    above the part's noisy top, further than ``near_m`` in 3-D)."""
    from scipy.spatial import cKDTree

    g = np.asarray(grasps, dtype=np.float64).reshape(-1, 17)
    if len(g) == 0 or len(thin_cloud) == 0:
        return np.zeros(len(g), dtype=bool)
    T = np.asarray(inp.T_world_cam, dtype=np.float64)
    thin_w = np.asarray(thin_cloud, dtype=np.float64) @ T[:3, :3].T + T[:3, 3]
    _, _, t = _world_grasps(g, inp)
    dist, _ = cKDTree(thin_w[:, :2]).query(t[:, :2], distance_upper_bound=near_m)
    return np.isfinite(dist) & (t[:, 2] < float(inp.workspace_min_m[2]) + fg_height_m)


def thin_part_grasps(grasps: np.ndarray, inp: DetectorInput, fitter, num_angles: int = THIN_ANGLES,
                     clearance_m: float = FIT_CLEARANCE_M, tol_m: float = THIN_ANGLE_TOL_M) -> np.ndarray:
    """Camera-frame grasps (n, 17) on thin parts, made from straight above: the approach becomes the
    world's -z, the closing axis the candidate's made horizontal and then turned about the vertical
    to the in-plane angle (of ``num_angles`` over pi) whose points in reach (``fitter``, a
    :class:`sbgrasp.nn.collision.JawFit`, at the full opening) span least: the narrowest way
    across the part, as the antipodal sampler's slab search finds it (spans within ``tol_m`` of
    the least: the angle nearest the candidate's). The opening becomes that span + 2 x
    ``clearance_m`` (capped); grasp point, depth and score are the candidate's."""
    from sbgrasp.grasp import MAX_WIDTH_M, ROT, WIDTH

    g = np.array(grasps, dtype=np.float64).reshape(-1, 17)
    n = len(g)
    if n == 0:
        return g
    Tr = np.asarray(inp.T_world_cam, dtype=np.float64)[:3, :3]
    Rw = Tr[None] @ g[:, ROT].reshape(n, 3, 3)
    a = np.array([0.0, 0.0, -1.0])
    y = Rw[:, :, 1].copy()
    flat = np.hypot(y[:, 0], y[:, 1]) < 1e-6           # closing axis vertical: use the gripper z instead
    y[flat] = Rw[flat, :, 2]
    y[:, 2] = 0.0
    y /= np.linalg.norm(y, axis=1, keepdims=True)
    z = np.cross(a, y)
    theta = np.arange(num_angles) * np.pi / num_angles
    yk = np.cos(theta)[None, :, None] * y[:, None] + np.sin(theta)[None, :, None] * z[:, None]  # (n, K, 3)
    Rk = np.stack([np.broadcast_to(a, yk.shape), yk, np.cross(a, yk)], axis=3)              # columns x y z
    Rk_cam = Tr.T[None, None] @ Rk                                                          # (n, K, 3, 3)
    copies = np.repeat(g, num_angles, axis=0)
    copies[:, ROT] = Rk_cam.reshape(-1, 9)
    copies[:, WIDTH] = MAX_WIDTH_M
    span = fitter.fit(copies, clearance_m=clearance_m, center=True)[:, WIDTH].reshape(n, num_angles)
    near = span <= span.min(axis=1, keepdims=True) + tol_m
    turn = np.minimum(np.arange(num_angles), num_angles - np.arange(num_angles))            # steps from the candidate's
    k = np.argmin(np.where(near, turn[None], num_angles), axis=1)
    g[:, ROT] = Rk_cam[np.arange(n), k].reshape(n, 9)
    g[:, WIDTH] = span[np.arange(n), k]
    return g


def narrow_way_grasps(batch: np.ndarray, inp: DetectorInput, fitter, eligible: np.ndarray, too_wide: np.ndarray,
                      clearance_m: float = FIT_CLEARANCE_M, center: bool = True,
                      min_width_m: float = NARROW_MIN_WIDTH_M, gain_m: float = NARROW_GAIN_M) -> np.ndarray:
    """The narrow way (in place): camera-frame hands ``batch`` (n, 17), already jaw-fitted, that are
    ``eligible``, straight down (world approach within 1 degree of -z) and opened at least
    ``min_width_m`` (or ``too_wide``: their part overfills the stroke) are turned about the vertical
    to the in-plane angle whose points in reach span least (:func:`thin_part_grasps`) and fitted
    again; a turned hand replaces its row where its opening is at least ``gain_m`` narrower. A
    ``too_wide`` hand is always replaced by its turned one, even where the part overfills the
    stroke every way (a can of 93 mm or more): it is then no longer dropped, and the table test and
    the collision check decide (what was judged on the dev protocols; docs/guide/detectors.md).
    Returns the (n,) bool mask of replaced rows."""
    from sbgrasp.grasp import WIDTH

    out = np.zeros(len(batch), dtype=bool)
    if len(batch) == 0:
        return out
    _, R, _ = _world_grasps(batch, inp)
    down = -R[:, 2, 0] >= NARROW_UPRIGHT_COS
    cand = np.asarray(eligible, dtype=bool) & down & ((batch[:, WIDTH] >= min_width_m) | np.asarray(too_wide, bool))
    if not cand.any():
        return out
    idx = np.flatnonzero(cand)
    alt = thin_part_grasps(batch[idx], inp, fitter, clearance_m=clearance_m)
    alt = fitter.fit(alt, clearance_m=clearance_m, center=center)
    now = np.where(np.asarray(too_wide, bool)[idx], np.inf, batch[idx, WIDTH])
    better = alt[:, WIDTH] <= now - gain_m
    batch[idx[better]] = alt[better]
    out[idx[better]] = True
    return out


def _band_segments(y: np.ndarray, band: np.ndarray, gap_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per band (rows of ``band``, (K, p) bool over the points' closing-axis coordinates ``y`` (p,),
    metres), the contiguous run of its points around ``y = 0`` that no gap wider than ``gap_m``
    splits (the antipodal sampler's slab): ``(y_lo, y_hi, count)``, each (K,); an empty band has
    ``count`` 0 and ``y_lo = y_hi = 0``. A stray point (table noise past the fingertips, a
    neighbour) beyond a gap neither widens the opening nor moves its middle."""
    ys = np.sort(np.where(band, y[None, :], np.inf), axis=1)
    n = band.sum(axis=1)
    with np.errstate(invalid="ignore"):  # inf - inf past the last point
        gap = np.diff(ys, axis=1) > gap_m
    seg = np.concatenate([np.zeros((len(ys), 1), dtype=np.int64), np.cumsum(gap, axis=1)], axis=1)
    # the run of the first point at or beyond y = 0, or of the last one if all lie below
    k0 = np.minimum((ys < 0.0).sum(axis=1), np.maximum(n - 1, 0))
    if ys.shape[1] > 1:   # ... or of the last one below 0 when that one is nearer
        below = np.maximum(k0 - 1, 0)
        rows = np.arange(len(ys))
        nearer = (k0 > 0) & (np.abs(ys[rows, below]) < np.abs(ys[rows, k0]))
        k0 = np.where(nearer, below, k0)
    seg0 = seg[np.arange(len(ys)), k0]
    member = (seg == seg0[:, None]) & np.isfinite(ys)
    count = member.sum(axis=1)
    has = count > 0
    y_lo = np.where(has, np.where(member, ys, np.inf).min(axis=1), 0.0)
    y_hi = np.where(has, np.where(member, ys, -np.inf).max(axis=1), 0.0)
    return y_lo, y_hi, count


def centre_closing_lines(grasps: np.ndarray, points: np.ndarray, tree=None, max_shift_m: float = CENTRE_MAX_SHIFT_M,
                         step_m: float = CENTRE_STEP_M, tol_m: float = CENTRE_TOL_M,
                         min_points: int = CENTRE_MIN_POINTS, finger_length_m: float | None = None,
                         finger_width_m: float | None = None, clearance_m: float | None = None,
                         gap_m: float = CENTRE_GAP_M) -> tuple[np.ndarray, np.ndarray]:
    """Move each grasp's closing line across the part it closes on, to the part's widest section.

    ``grasps`` (n, 17) and ``points`` (m, 3, the observed cloud: the jaw fit's voxelised CD cloud)
    share one frame (the camera's; metres); ``tree``: a ``scipy.spatial.cKDTree`` of ``points``
    (built when None). In each grasp's gripper frame (x approach, y closing axis, z across both)
    the jaw band at offset ``c`` holds the points with ``depth - finger_length < x < depth``,
    ``|y| <= MAX_WIDTH_M / 2 + finger_width`` and ``|z - c| < height / 2``; its span is that of
    its run of points around ``y = 0`` that no gap wider than ``gap_m`` splits
    (:func:`_band_segments`). Over the offsets ``c`` in ``[-max_shift_m, max_shift_m]`` (steps of
    ``step_m``) with at least ``min_points`` points in the band, the offsets whose span is within
    ``tol_m`` of the widest form a run around the widest one; the grasp point moves by the middle
    of that run along the gripper z. A round part (a can seen from above: spans
    ``2 sqrt(r^2 - (c - c0)^2)``) is then closed on across its axis ``c0`` instead of on an
    off-centre chord, whose contacts face away from the closing axis and squeeze the part out;
    a part of even width (a box face) only moves towards the middle of its extent within the
    search. On the new line the jaws are centred along the closing axis on the band's run and
    opened to its span + 2 ``clearance_m`` (default ``FIT_CLEARANCE_M``; capped at
    ``MAX_WIDTH_M``): the jaw fit, measured over the whole stroke (the network's opening would cut
    a chord short), without a stray point beyond a gap. The closing axis, approach, depth and
    score are kept; run the table test and the CD afterwards, not the jaw fit.

    Returns ``(moved grasps (n, 17), shift (n,), widest (n,))``: the offset applied along each
    grasp's gripper z (metres) and the span of the widest band (metres; NaN where no band held
    enough points: such a grasp is unchanged, and the jaw fit should fit it)."""
    from scipy.spatial import cKDTree

    from sbgrasp.grasp import DEPTH, HEIGHT, MAX_WIDTH_M, ROT, TRANS, WIDTH
    from sbgrasp.nn.collision import FINGER_LENGTH_M, FINGER_WIDTH_M

    fl = FINGER_LENGTH_M if finger_length_m is None else float(finger_length_m)
    fw = FINGER_WIDTH_M if finger_width_m is None else float(finger_width_m)
    g = np.array(grasps, dtype=np.float64).reshape(-1, 17)
    P = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    clearance = FIT_CLEARANCE_M if clearance_m is None else float(clearance_m)
    shift = np.zeros(len(g))
    along = np.zeros(len(g))
    width = np.zeros(len(g))
    widest = np.full(len(g), np.nan)
    if len(g) == 0 or len(P) == 0:
        return g, shift, widest
    if tree is None:
        tree = cKDTree(P)
    k = int(np.floor(max_shift_m / step_m + 1e-9))
    offsets = np.arange(-k, k + 1) * step_m                                     # (K,)
    R = g[:, ROT].reshape(-1, 3, 3)
    half_y = MAX_WIDTH_M / 2 + fw
    for i in range(len(g)):
        d, hh = g[i, DEPTH], g[i, HEIGHT] / 2
        centre = g[i, TRANS] + R[i, :, 0] * (d - fl / 2)
        radius = float(np.sqrt((fl / 2) ** 2 + half_y ** 2 + (max_shift_m + hh) ** 2)) + 1e-6
        idx = tree.query_ball_point(centre, radius)
        if len(idx) < min_points:
            continue
        q = (P[idx] - g[i, TRANS]) @ R[i]                                     # gripper frame
        keep = (q[:, 0] > d - fl) & (q[:, 0] < d) & (np.abs(q[:, 1]) <= half_y) & (np.abs(q[:, 2]) < max_shift_m + hh)
        q = q[keep]
        if len(q) < min_points:
            continue
        band = np.abs(q[None, :, 2] - offsets[:, None]) < hh                    # (K, p)
        y_lo, y_hi, count = _band_segments(q[:, 1], band, gap_m)
        span = y_hi - y_lo
        full = count >= min_points
        # the part the line closes on: the run of populated offsets around the candidate's own (c = 0)
        if not full.any():
            continue
        c0 = int(np.argmin(np.where(full, np.abs(offsets), np.inf)))
        a = b = c0
        while a > 0 and full[a - 1]:
            a -= 1
        while b < len(offsets) - 1 and full[b + 1]:
            b += 1
        span[:a] = span[b + 1:] = -np.inf
        span = np.where(full, span, -np.inf)
        best = int(np.argmax(span))
        if not np.isfinite(span[best]):
            continue
        near = span >= span[best] - tol_m
        lo = hi = best                                   # the run of near-widest offsets around the widest
        while lo > 0 and near[lo - 1]:
            lo -= 1
        while hi < len(offsets) - 1 and near[hi + 1]:
            hi += 1
        m = (lo + hi) // 2                               # the middle of the run (a half step: the lower)
        shift[i] = offsets[m]
        along[i] = 0.5 * (y_lo[m] + y_hi[m])
        width[i] = min(MAX_WIDTH_M, span[m] + 2.0 * clearance)
        widest[i] = span[best]
    g[:, TRANS] += R[:, :, 2] * shift[:, None] + R[:, :, 1] * along[:, None]
    measured = np.isfinite(widest)
    g[measured, WIDTH] = width[measured]
    return g, shift, widest


def snap_upright(grasps: np.ndarray, inp: DetectorInput, max_tilt_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """Camera-frame grasps (n, 17) whose approach is within ``max_tilt_deg`` (degrees) of straight
    down (world ``-z``), made straight down: the approach becomes the world's ``-z``, the closing
    axis the candidate's made horizontal (world frame), about the same grasp point; depth, width
    and score are kept. The network's most upright views lean 6-8 degrees, so its fingers slant
    against the vertical wall of an upright part (a can) over their 6 cm, into the side the camera
    does not see. Returns ``(grasps, snapped (n,) bool)``."""
    from sbgrasp.grasp import ROT

    g = np.array(grasps, dtype=np.float64).reshape(-1, 17)
    n = len(g)
    if n == 0 or max_tilt_deg <= 0:
        return g, np.zeros(n, dtype=bool)
    Tr = np.asarray(inp.T_world_cam, dtype=np.float64)[:3, :3]
    Rw = Tr[None] @ g[:, ROT].reshape(n, 3, 3)
    y = Rw[:, :, 1].copy()
    y[:, 2] = 0.0
    norm = np.linalg.norm(y, axis=1)
    snap = (-Rw[:, 2, 0] >= np.cos(np.deg2rad(max_tilt_deg))) & (norm > 1e-6)
    if not snap.any():
        return g, snap
    a = np.array([0.0, 0.0, -1.0])
    ys = y[snap] / norm[snap, None]
    Rn = np.stack([np.broadcast_to(a, ys.shape), ys, np.cross(a, ys)], axis=2)   # columns x y z
    g[snap, ROT] = (Tr.T[None] @ Rn).reshape(-1, 9)
    return g, snap


def anchor_to_top(grasps: np.ndarray, points: np.ndarray, tree=None, max_depth_m: float | None = None,
                  finger_length_m: float | None = None, deep: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Move each grasp's point back along its approach to the top of what its jaws close on.

    ``grasps`` (n, 17) and ``points`` (m, 3) share one frame (the camera's; metres); ``tree``: a
    ``scipy.spatial.cKDTree`` of ``points`` (built when None). In the gripper frame the points
    between the jaws and up to a finger length behind them, where the palm would be
    (``depth - 2 finger_length < x < depth``, ``|y| <= width / 2``, ``|z| < height / 2``), reach
    up to ``x_top`` (their least x, the first surface along the approach). Where that lies behind
    the grasp point (``x_top < 0``: a point on the side of a can below its top, the network's
    usual grasp point on a part seen from the side) the grasp point moves to ``x_top`` and the
    depth becomes ``min(depth - x_top, max_depth_m)``: the fingertips
    stay where they were or rise to ``max_depth_m`` (default ``MAX_DEPTH_M``, the labels'
    deepest) below the top, and the palm, a finger length behind them, clears the part's top
    by at least ``finger_length - max_depth_m``. With ``deep`` every grasp with a point between
    the jaws gets its point at ``x_top`` (forward, where it lay above the part) and the depth
    ``max_depth_m`` (the antipodal sampler's deepest: jaws that close only on the upper part of a
    lying can squeeze it out upwards). Run it after the jaw fit (it reads the opening).

    Returns ``(grasps (n, 17), rise (n,))``: how far each grasp point moved back (metres; < 0:
    forward, with ``deep`` only)."""
    from scipy.spatial import cKDTree

    from sbgrasp.grasp import DEPTH, HEIGHT, MAX_DEPTH_M, ROT, TRANS, WIDTH
    from sbgrasp.nn.collision import FINGER_LENGTH_M

    fl = FINGER_LENGTH_M if finger_length_m is None else float(finger_length_m)
    dmax = MAX_DEPTH_M if max_depth_m is None else float(max_depth_m)
    g = np.array(grasps, dtype=np.float64).reshape(-1, 17)
    P = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    rise = np.zeros(len(g))
    if len(g) == 0 or len(P) == 0:
        return g, rise
    if tree is None:
        tree = cKDTree(P)
    R = g[:, ROT].reshape(-1, 3, 3)
    for i in range(len(g)):
        d, hw, hh = g[i, DEPTH], g[i, WIDTH] / 2, g[i, HEIGHT] / 2
        centre = g[i, TRANS] + R[i, :, 0] * (d - fl)
        idx = tree.query_ball_point(centre, float(np.sqrt(fl ** 2 + hw ** 2 + hh ** 2)) + 1e-6)
        if not idx:
            continue
        q = (P[idx] - g[i, TRANS]) @ R[i]
        inside = (q[:, 0] > d - 2 * fl) & (q[:, 0] < d) & (np.abs(q[:, 1]) <= hw) & (np.abs(q[:, 2]) < hh)
        if not inside.any():
            continue
        x_top = float(q[inside, 0].min())
        if x_top < 0.0 or deep:          # (deep: a point above the part moves forward onto its top)
            rise[i] = -x_top
            g[i, DEPTH] = dmax if deep else min(d - x_top, dmax)
    g[:, TRANS] -= R[:, :, 0] * rise[:, None]
    return g, rise


#: the can steps' settings as a run made before they existed ran them: off
CAN_STEPS_OFF = {"centre_closing": False, "snap_upright_deg": 0.0, "top_anchor": False, "thin_part_precedence": False,
                 "narrow_way": False}


def default_centre_closing(fit_width) -> bool:
    """``centre_closing`` when not given: ``CENTRE_CLOSING`` where the jaw fit (``fit_width``) is
    ``"center"``, which refits the moved jaws; off for any other fit."""
    return bool(CENTRE_CLOSING) and fit_width == "center"


def can_step_settings(kwargs: dict | None = None, recorded: dict | None = None) -> dict:
    """The can steps' settings: as a learned detector built with ``kwargs`` records them (the
    defaults, the centring only where ``fit_width`` is ``"center"``), or, with ``recorded``, as a
    run's recorded detector settings hold them (absent keys: :data:`CAN_STEPS_OFF`, the code before
    the steps). Values normalised (bool, float, ``"deep"``) so that the two compare;
    ``thin_part_precedence`` as it acts: off where no other step moves a hand."""
    if recorded is not None:
        got = {k: recorded.get(k, v) for k, v in CAN_STEPS_OFF.items()}
    else:
        kw = dict(kwargs or {})
        centre = kw.get("centre_closing")
        if centre is None:
            centre = default_centre_closing(kw.get("fit_width", "center"))
        got = {"centre_closing": centre, "snap_upright_deg": kw.get("snap_upright_deg", SNAP_UPRIGHT_DEG),
               "top_anchor": kw.get("top_anchor", TOP_ANCHOR),
               "thin_part_precedence": kw.get("thin_part_precedence", THIN_PART_PRECEDENCE),
               "narrow_way": kw.get("narrow_way", NARROW_WAY)}
    anchor = got["top_anchor"]
    out = {"centre_closing": bool(got["centre_closing"]), "snap_upright_deg": float(got["snap_upright_deg"]),
           "top_anchor": anchor if anchor == "deep" else bool(anchor)}
    # the narrow way turns straight-down, jaw-fitted hands only: it acts where the upright snap makes
    # them and a jaw fit measures them
    fit = (recorded if recorded is not None else (kwargs or {})).get("fit_width", "center")
    out["narrow_way"] = bool(got["narrow_way"]) and out["snap_upright_deg"] > 0 and bool(fit)
    moves = out["centre_closing"] or out["snap_upright_deg"] > 0 or bool(out["top_anchor"]) or out["narrow_way"]
    out["thin_part_precedence"] = bool(got["thin_part_precedence"]) and moves
    return out


class LearnedDetector:
    """A trained grasp model behind the detector protocol (see the module docstring)."""

    privileged = False

    def __init__(self, variant: str = "full", strategy: str = "plain", collision_detection: bool = True,
                 weights=None, seg_weights=None, threads: int | None = None, seed: int = 0, name: str | None = None,
                 collision_config=None, min_seeds: int = DEFAULT_MIN_SEEDS, all_seeds: bool = False,
                 read: str | None = None, crop_margin_m: float = MARGIN_M, fg_height_m: float = FG_HEIGHT_M,
                 fit_width: bool | str = "center", upright_power: float = UPRIGHT_POWER,
                 fit_clearance_m: float = FIT_CLEARANCE_M, cluster_max_seeds: int | None = None,
                 cluster_max_votes: int = CLUSTER_MAX_VOTES, thin_parts: bool = True,
                 centre_closing: bool | None = None, snap_upright_deg: float = SNAP_UPRIGHT_DEG,
                 top_anchor: bool | str = TOP_ANCHOR, thin_part_precedence: bool = THIN_PART_PRECEDENCE,
                 narrow_way: bool = NARROW_WAY):
        import torch

        if strategy not in ("plain", "fs", "obs"):
            raise ValueError(f"unknown sampling strategy {strategy!r}")
        if threads:
            torch.set_num_threads(int(threads))
        self.variant = variant
        self.strategy = strategy
        self.collision_detection = bool(collision_detection)
        if fit_width not in (False, True, "center"):
            raise ValueError(f"fit_width must be false, true or 'center', got {fit_width!r}")
        self.fit_width = fit_width
        self.upright_power = float(upright_power)
        self.fit_clearance_m = float(fit_clearance_m)
        if not 0.0 <= self.fit_clearance_m <= 0.03:
            raise ValueError(f"fit_clearance_m must be in [0, 0.03] m, got {fit_clearance_m!r}")
        if not 0.0 <= self.upright_power <= 100.0:
            raise ValueError(f"upright_power must be in [0, 100], got {upright_power!r}")
        if isinstance(collision_config, dict):  # from the command line: --detector-arg collision_config='{...}'
            from sbgrasp.nn.collision import CollisionConfig

            try:
                collision_config = CollisionConfig(**collision_config)
            except TypeError as e:
                raise ValueError(f"collision_config: {e}") from None
        self.collision_config = collision_config
        self.weights_file = Path(weights or weights_path(variant))
        self.model, self.meta = _load(self.weights_file, variant)
        self.config = self.model.config
        self.seg_model = None
        if strategy != "plain":
            self.seg_weights_file = Path(seg_weights or weights_path("seg", self.config.preset))
            self.seg_model, self.seg_meta = _load(self.seg_weights_file, "seg")
        if cluster_max_seeds is None:  # the seg net's own cap, if lower
            cluster_max_seeds = min(CLUSTER_MAX_SEEDS, self.seg_model.config.ms_max_seeds) if self.seg_model \
                else CLUSTER_MAX_SEEDS
        self.cluster_max_seeds = int(cluster_max_seeds)
        self.cluster_max_votes = int(cluster_max_votes)
        if self.cluster_max_seeds < 1 or self.cluster_max_votes < 1:
            raise ValueError(f"cluster_max_seeds and cluster_max_votes must be >= 1, got "
                             f"{cluster_max_seeds!r}, {cluster_max_votes!r}")
        self.seed = int(seed)
        self.min_seeds = int(min_seeds)
        self.all_seeds = bool(all_seeds)
        self.crop_margin_m = float(crop_margin_m)
        if not 0.0 <= self.crop_margin_m <= 0.5:
            raise ValueError(f"crop_margin_m must be in [0, 0.5] m, got {crop_margin_m!r}")
        if not isinstance(thin_parts, (bool, np.bool_)):
            raise ValueError(f"thin_parts must be true or false, got {thin_parts!r}")
        self.thin_parts = bool(thin_parts)
        if centre_closing is None:
            centre_closing = default_centre_closing(fit_width)
        if not isinstance(centre_closing, (bool, np.bool_)):
            raise ValueError(f"centre_closing must be true or false, got {centre_closing!r}")
        if centre_closing and fit_width != "center":
            raise ValueError("centre_closing needs fit_width='center' (the fit refits the moved jaws)")
        self.centre_closing = bool(centre_closing)
        self.snap_upright_deg = float(snap_upright_deg)
        if top_anchor not in (False, True, "deep"):
            raise ValueError(f"top_anchor must be false, true or 'deep', got {top_anchor!r}")
        self.top_anchor = top_anchor if top_anchor == "deep" else bool(top_anchor)
        if not 0.0 <= self.snap_upright_deg <= 30.0:
            raise ValueError(f"snap_upright_deg must be in [0, 30] degrees, got {snap_upright_deg!r}")
        if not isinstance(thin_part_precedence, (bool, np.bool_)):
            raise ValueError(f"thin_part_precedence must be true or false, got {thin_part_precedence!r}")
        self.thin_part_precedence = bool(thin_part_precedence)
        if not isinstance(narrow_way, (bool, np.bool_)):
            raise ValueError(f"narrow_way must be true or false, got {narrow_way!r}")
        self.narrow_way = bool(narrow_way)
        self.fg_height_m = float(fg_height_m)
        if not 0.0 <= self.fg_height_m <= 0.2:
            raise ValueError(f"fg_height_m must be in [0, 0.2] m, got {fg_height_m!r}")
        from sbgrasp.nn.decode import READ_MODES, decode_options

        self.decode = decode_options(self.config)
        if read is not None:
            if read not in READ_MODES:
                raise ValueError(f"read must be one of {READ_MODES}, got {read!r}")
            self.decode["read"] = read
        self.last_counts: dict[str, int] = {}
        self.name = name or (variant if strategy == "plain" else f"{variant}+{strategy}")
        self.last_timing: dict[str, float] = {}

    def settings(self) -> dict:
        """The effective options (defaults included) and the weights behind them, JSON-ready: what
        the trial runner records in ``config.json`` beside the keywords it was given."""
        from dataclasses import asdict

        from sbgrasp.nn.collision import CollisionConfig

        def weights(path):
            import hashlib

            path = Path(path).resolve()
            root = WEIGHTS_DIR.parent.parent
            shown = str(path.relative_to(root)) if path.is_relative_to(root) else str(path)
            return {"path": shown, "sha256": hashlib.sha256(path.read_bytes()).hexdigest()[:16]}

        out = {"variant": self.variant, "strategy": self.strategy, "collision_detection": self.collision_detection,
               "collision_config": asdict(self.collision_config or CollisionConfig()), "min_seeds": self.min_seeds,
               "all_seeds": self.all_seeds, "read": self.decode.get("read"), "crop_margin_m": self.crop_margin_m,
               "fg_height_m": self.fg_height_m, "thin_parts": self.thin_parts, "centre_closing": self.centre_closing,
               "snap_upright_deg": self.snap_upright_deg, "top_anchor": self.top_anchor,
               "thin_part_precedence": self.thin_part_precedence, "narrow_way": self.narrow_way,
               "fit_width": self.fit_width,
               "fit_clearance_m": self.fit_clearance_m,
               "upright_power": self.upright_power, "seed": self.seed, "weights": weights(self.weights_file)}
        if self.seg_model is not None:
            out["seg_weights"] = weights(self.seg_weights_file)
            if self.strategy == "obs":
                out.update(cluster_max_seeds=self.cluster_max_seeds, cluster_max_votes=self.cluster_max_votes)
        return out

    def _view_weights(self, inp: DetectorInput):
        """(1, V) tensor: ``upright ** upright_power`` of each of the model's views (camera frame;
        approach = -view; upright = -approach_z in the world frame, clipped to [0, 1])."""
        import torch

        views = self.model.approach.views.double().numpy()                   # (V, 3) camera frame
        up = (views @ np.asarray(inp.T_world_cam, dtype=np.float64)[:3, :3].T)[:, 2]  # world view z
        return torch.from_numpy(np.clip(up, 0.0, 1.0) ** self.upright_power).float().unsqueeze(0)

    def detect(self, inp: DetectorInput) -> np.ndarray:
        import torch

        from sbgrasp.grasp import WIDTH, sort_by_score
        from sbgrasp.nn.decode import decode_candidates
        from sbgrasp.nn.sampling import predict_with_sampling

        t0 = time.perf_counter()
        rng = np.random.default_rng([self.seed, max(0, int(inp.trial)), max(0, int(inp.attempt))])
        scene, cd_cloud, thin_cloud = _clouds_and_thin(inp, self.fg_height_m, self.crop_margin_m,  # one pass
                                                       TABLE_BAND_M, self.thin_parts)
        pts = _sample(scene, self.config.num_points, rng)
        t1 = time.perf_counter()
        if len(pts) == 0:
            self.last_timing = {"preprocess": t1 - t0, "network": 0.0, "decode": 0.0, "cd": 0.0}
            self.last_counts = {"seeds": 0, "candidates": 0, "table_ok": 0, "cd_ok": 0, "grasps": 0}
            return np.zeros((0, 17))
        x = torch.from_numpy(pts.astype(np.float32)).unsqueeze(0)
        graspable_only = not self.all_seeds
        view_weights = self._view_weights(inp) if self.upright_power > 0 else None
        with torch.no_grad():
            pred = predict_with_sampling(self.model, x, self.strategy, seg_model=self.seg_model,
                                         graspable_only=graspable_only, min_seeds=self.min_seeds,
                                         view_weights=view_weights,
                                         cluster={"max_seeds": self.cluster_max_seeds,
                                                  "max_votes": self.cluster_max_votes})
        t2 = time.perf_counter()
        # float64 rows, widths clipped in float64 (a float32 0.1 reads 0.1000000015)
        grasps, seeds = decode_candidates(pred, graspable_only=graspable_only, min_seeds=self.min_seeds,
                                          per_depth=True, **self.decode)[0]
        grasps[:, WIDTH] = np.clip(grasps[:, WIDTH], 0.0, 0.1)
        self.last_strategy_used = int(pred["strategy_used"][0])
        counts = {"seeds": int(len(np.unique(seeds))), "candidates": int(len(grasps))}
        t3 = time.perf_counter()
        grasps, fit_s = self._best_valid_per_seed(grasps, seeds, inp, cd_cloud, counts, thin_cloud)
        counts["grasps"] = int(len(grasps))
        t4 = time.perf_counter()
        # decode = candidates + jaw fits, cd = table test + CD + ranking
        self.last_timing = {"preprocess": t1 - t0, "network": t2 - t1, "decode": t3 - t2 + fit_s,
                            "cd": t4 - t3 - fit_s}
        self.last_counts = counts
        return sort_by_score(np.asarray(grasps, dtype=np.float64).reshape(-1, 17))

    def _best_valid_per_seed(self, grasps: np.ndarray, seeds: np.ndarray, inp: DetectorInput,
                             cd_cloud: np.ndarray, counts: dict,
                             thin_cloud: np.ndarray | None = None) -> tuple[np.ndarray, float]:
        """Per seed, the best-ranked candidate that survives the jaw fit, the table test and the CD
        (steps 0-3 of the module docstring), scored ``score x upright ** upright_power``; rows in
        seed order. Candidates are checked lazily, in rounds: each seed's best candidate first,
        then the next one of the seeds whose candidate failed. The fit and the checks are per
        candidate and leave the ranking (score, rotation) as it was, so this returns what
        checking every candidate and keeping each seed's best would, at a fraction of the fits.
        Fills ``counts`` (``checked``: candidates fitted and tested; ``table_ok`` / ``cd_ok``: of
        those, passing the table test / both). Returns ``(grasps, seconds spent in the fits)``."""
        from sbgrasp.grasp import DEPTH, MAX_WIDTH_M, SCORE

        g = np.array(grasps, dtype=np.float64).reshape(-1, 17)
        seeds = np.asarray(seeds).reshape(-1)
        # grasps on thin parts are made from straight above (upright 1), in the lazy rounds below
        thin = on_thin_part(g, thin_cloud) if self.thin_parts and thin_cloud is not None \
            else np.zeros(len(g), dtype=bool)
        if self.upright_power > 0 and len(g):
            _, R, _ = _world_grasps(g, inp)
            g[~thin, SCORE] *= np.clip(-R[~thin, 2, 0], 0.0, 1.0) ** self.upright_power
        order = np.lexsort((-g[:, SCORE], seeds))  # by seed, best first, ties by index
        group_start = np.ones(len(order), dtype=bool)
        group_start[1:] = seeds[order][1:] != seeds[order][:-1]
        group = np.cumsum(group_start) - 1                     # seed group of each sorted row
        rank = np.arange(len(order)) - np.flatnonzero(group_start)[group]
        n_groups = int(group[-1]) + 1 if len(order) else 0
        chosen = np.full(n_groups, -1, dtype=np.int64)         # row index into ``g`` per group
        fitter = detector = None
        if (self.fit_width or thin.any()) and len(g):
            from sbgrasp.nn.collision import JawFit

            fitter = JawFit(cd_cloud)
        tree = None
        if (self.centre_closing or self.top_anchor) and fitter is not None and len(fitter.points):
            from scipy.spatial import cKDTree

            tree = cKDTree(fitter.points)
        if self.collision_detection and len(g):
            from sbgrasp.nn.collision import ModelFreeCollisionDetector

            detector = ModelFreeCollisionDetector(cd_cloud, self.collision_config)
        checked = table_ok = cd_ok = checked_thin = centred = snapped_n = anchored = kept_unmoved = rejected_wide = 0
        onto_thin = narrowed = 0
        t_fit = 0.0
        for r in range(int(rank.max()) + 1 if len(order) else 0):
            pick = (rank == r) & (chosen[group] < 0)
            if not pick.any():
                break
            rows, grp = order[pick], group[pick]
            batch = g[rows]
            t = time.perf_counter()
            on_thin = thin[rows]
            if on_thin.any():
                batch[on_thin] = thin_part_grasps(batch[on_thin], inp, fitter, clearance_m=self.fit_clearance_m)
                checked_thin += int(on_thin.sum())
            moved = np.zeros(len(rows), dtype=bool)      # snapped upright or centred (steps 0a, 0b)
            too_wide = np.zeros(len(rows), dtype=bool)   # the part's widest section overfills the stroke
            fitted = np.zeros(len(rows), dtype=bool)     # the centring fitted the jaws already
            unmoved = batch.copy()
            wide_unturned = np.zeros(len(rows), dtype=bool)   # too wide as they were, turned narrow
            if self.snap_upright_deg > 0 and (~on_thin).any():
                batch[~on_thin], snapped = snap_upright(batch[~on_thin], inp, self.snap_upright_deg)
                moved[~on_thin] = snapped
                snapped_n += int(snapped.sum())
            if tree is not None and self.centre_closing and (~on_thin).any():
                batch[~on_thin], shift, widest = centre_closing_lines(batch[~on_thin], fitter.points, tree,
                                                                      clearance_m=self.fit_clearance_m)
                fitted[~on_thin] = np.isfinite(widest)
                centred += int((shift != 0.0).sum())
                moved[~on_thin] |= shift != 0.0
                too_wide[~on_thin] = widest > MAX_WIDTH_M - 2 * CENTRE_MIN_CLEARANCE_M   # (NaN: False)
            if fitter is not None and self.fit_width and not fitted.all():
                batch[~fitted] = fitter.fit(batch[~fitted], clearance_m=self.fit_clearance_m,
                                            center=self.fit_width == "center")
            if self.narrow_way and self.fit_width and fitter is not None and len(fitter.points) and (~on_thin).any():
                turned = narrow_way_grasps(batch, inp, fitter, ~on_thin, too_wide, self.fit_clearance_m,
                                           center=self.fit_width == "center")
                moved |= turned
                wide_unturned |= too_wide          # (their own line stays too wide: never retried)
                too_wide &= ~turned
                narrowed += int(turned.sum())
            if tree is not None and self.top_anchor and (~on_thin).any():
                before = batch[~on_thin]
                batch[~on_thin], rise = anchor_to_top(before, fitter.points, tree, deep=self.top_anchor == "deep")
                changed = (rise != 0) | (batch[~on_thin][:, DEPTH] != before[:, DEPTH])
                anchored += int(changed.sum())
                moved[~on_thin] |= changed
            lift = on_thin.copy()   # the table test lifts thin-part grasps instead of dropping them
            if self.thin_part_precedence and moved.any() and fitter is not None and thin_cloud is not None \
                    and len(thin_cloud):
                onto = np.zeros(len(rows), dtype=bool)   # moved onto a thin part: a thin-part grasp (step 0c)
                onto[moved] = over_thin_part(batch[moved], inp, thin_cloud, self.fg_height_m)
                if onto.any():
                    across = thin_part_grasps(batch[onto], inp, fitter, clearance_m=self.fit_clearance_m)
                    if self.fit_width:   # the jaw fit, as the candidates found on a thin part get it above
                        across = fitter.fit(across, clearance_m=self.fit_clearance_m, center=self.fit_width == "center")
                    batch[onto] = across
                    lift |= onto
                    onto_thin += int(onto.sum())
            t_fit += time.perf_counter() - t
            ok, n_table = self._check(batch, inp, lift, detector)
            ok &= ~too_wide
            rejected_wide += int(too_wide.sum())
            if detector is not None and moved.any():  # a moved line that fails: the candidate's own line
                back = moved & ~ok & ~too_wide & ~wide_unturned
                if back.any():
                    t = time.perf_counter()
                    retry = unmoved[back]
                    if fitter is not None and self.fit_width:
                        retry = fitter.fit(retry, clearance_m=self.fit_clearance_m, center=self.fit_width == "center")
                    t_fit += time.perf_counter() - t
                    ok_back, _ = self._check(retry, inp, on_thin[back], detector)
                    idx = np.flatnonzero(back)
                    batch[idx[ok_back]] = retry[ok_back]
                    ok[idx[ok_back]] = True
                    kept_unmoved += int(ok_back.sum())
            if detector is not None:
                table_ok += n_table
                cd_ok += int(ok.sum())
            checked += len(rows)
            g[rows[ok]] = batch[ok]  # (rows of later rounds are other rows: in place is safe)
            chosen[grp[ok]] = rows[ok]
        if detector is not None:
            counts.update(checked=checked, thin=checked_thin, table_ok=table_ok, cd_ok=cd_ok)
            if self.centre_closing or self.snap_upright_deg > 0 or self.top_anchor:
                counts.update(centred=centred, snapped=snapped_n, anchored=anchored, kept_unmoved=kept_unmoved,
                              too_wide=rejected_wide, onto_thin=onto_thin)
            if self.narrow_way:
                counts["narrowed"] = narrowed
        return g[chosen[chosen >= 0]], t_fit

    @staticmethod
    def _check(batch: np.ndarray, inp: DetectorInput, on_thin: np.ndarray, detector) -> tuple[np.ndarray, int]:
        """``(ok (n,) bool, number passing the table test)`` of camera-frame grasps ``batch`` (n, 17):
        the table test (which may shorten a depth or lift a thin-part grasp: ``batch`` is updated in
        place) and the model-free CD ``detector``; all pass without one."""
        if detector is None:
            return np.ones(len(batch), dtype=bool), len(batch)
        fitted, ok = fit_above_table(batch, inp, lift=on_thin)
        batch[:] = fitted
        n_table = int(ok.sum())
        if ok.any():
            collide, empty = detector.detect(batch[ok])
            ok[np.flatnonzero(ok)] = ~collide & ~empty
        return ok, n_table


def _factory(variant: str, strategy: str):
    def make(**kw):
        return LearnedDetector(variant=variant, strategy=strategy, **kw)

    return make


LEARNED_DETECTORS = ("baseline", "full", "full+fs", "full+obs")
_VARIANT_STRATEGY = {"baseline": ("baseline", "plain"), "full": ("full", "plain"),
                     "full+fs": ("full", "fs"), "full+obs": ("full", "obs")}


def factories() -> dict:
    """The learned detectors by registry name: ``{name: make(**kw) -> LearnedDetector}``, for the
    registry to register (:mod:`sbgrasp.detectors.registry` calls it; this module needs no registry)."""
    return {name: _factory(*_VARIANT_STRATEGY[name]) for name in LEARNED_DETECTORS}

