"""Realism factors and profiles (sbgrasp.sim.realism), without a simulator: the profiles resolve,
ideal draws nothing, each factor's draw has the configured size, draws are seeded per trial and
paired across levels, the stereo model loses thin parts, bad input is refused with the field and
its units. The factors in a PyBullet cell: tests/test_realism_sim.py."""

import dataclasses
import json

import numpy as np
import pytest

from sbgrasp.core.camera import d435_640x360
from sbgrasp.sim import noise, realism as R
from sbgrasp.sim.cell import CellConfig
from sbgrasp.trials.protocol import Protocol, ProtocolError, builtin_protocol_dir, check_realism

SEEDS = range(250)


# ----------------------------------------------------------------------------- profiles


def test_profiles_resolve_and_round_trip():
    assert R.resolve_realism("ideal") == R.RealismConfig() and not R.resolve_realism(None).active
    for name in ("realistic", "harsh"):
        cfg = R.resolve_realism(name)
        assert cfg.profile == name and cfg.active and all(cfg.family_active(f) for f in R.FAMILIES)
        assert R.RealismConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg
        cell = CellConfig(realism=cfg)
        assert CellConfig.from_dict(json.loads(json.dumps(cell.to_dict()))).realism == cfg
    # harsh is at the hard end of every range
    real, harsh = R.PROFILES["realistic"], R.PROFILES["harsh"]
    assert harsh.camera.translation_std_mm > real.camera.translation_std_mm
    assert harsh.camera.rotation_std_deg > real.camera.rotation_std_deg
    assert harsh.stereo.window_px > real.stereo.window_px
    assert harsh.execution.translation_std_mm > real.execution.translation_std_mm
    for m in R.MATERIALS:
        assert harsh.objects.friction_range(m)[1] <= real.objects.friction_range(m)[1]
    assert harsh.gripper.pad_stiffness_n_per_m < real.gripper.pad_stiffness_n_per_m  # softer pads


def test_overrides_level_and_one_factor():
    cfg = R.resolve_realism({"profile": "realistic", "level": 0.5, "camera": {"rotation_std_deg": 1.0}})
    assert cfg.profile == "realistic (modified)" and cfg.level == 0.5
    assert cfg.camera.rotation_std_deg == 1.0 and cfg.camera.translation_std_mm == 1.0  # the rest from the profile
    assert cfg.execution == R.REALISTIC.execution
    assert R.resolve_realism({"profile": "harsh", "level": 0}).active is False
    only = R.HARSH.only("stereo")
    assert only.family_active("stereo") and not any(only.family_active(f) for f in R.FAMILIES if f != "stereo")
    # a CellConfig takes the dict form too (config.json)
    assert CellConfig(realism=R.REALISTIC.to_dict()).realism == R.REALISTIC


@pytest.mark.parametrize("spec, words", [
    ("bogus", ["unknown realism profile 'bogus'", "ideal, realistic, harsh"]),
    ({"profile": "nope"}, ["unknown realism profile 'nope'", "ideal, realistic, harsh"]),
    ({"camera": {"translation_std_mm": -1}}, ["realism.camera.translation_std_mm", "millimetres"]),
    ({"camera": {"rotation_std_deg": "big"}}, ["realism.camera.rotation_std_deg", "degrees"]),
    ({"camera": {"translation_mm": 1}}, ["unknown setting(s) translation_mm", "translation_std_mm"]),
    ({"objects": {"friction_metal": [0.6, 0.3]}}, ["realism.objects.friction_metal", "low <= high"]),
    ({"gripper": {"pad_damping_n_s_per_m": 10}}, ["pad_stiffness_n_per_m", "newtons per metre"]),
    ({"level": -1}, ["realism.level", ">= 0"]),
    ({"lighting": {}}, ["unknown realism setting(s) lighting", "camera"]),
    ({"stereo": 3}, ["realism.stereo must be an object"]),
])
def test_bad_input_names_the_field_and_units(spec, words):
    with pytest.raises(R.RealismError) as err:
        R.resolve_realism(spec)
    for w in words:
        assert w in str(err.value)
    with pytest.raises(ProtocolError, match="field 'realism'"):  # the protocol's error says which field
        Protocol.from_dict({"name": "p", "kind": "isolated", "realism": spec})


def test_protocol_field_defaults_to_ideal_and_shipped_protocols_are_ideal():
    p = Protocol(name="p", kind="clutter")
    assert p.realism == "ideal" and p.to_dict()["realism"] == "ideal"
    assert Protocol.from_dict({**p.to_dict(), "realism": "harsh"}).realism == "harsh"
    with pytest.raises(ProtocolError, match="one of ideal, realistic, harsh"):
        Protocol(name="p", kind="clutter", realism="real")
    with pytest.raises(ProtocolError, match="field 'realism' must be"):
        Protocol(name="p", kind="clutter", realism=3)
    assert check_realism({"profile": "realistic", "level": 0.5})["level"] == 0.5
    # every shipped protocol runs the ideal cell (the regression benchmarks do not move) except the
    # harder sealed tests, which say so in their names
    harder = {"isolated_hard_test", "isolated_test_realistic", "clutter_test_realistic"}
    with_realism = set()
    for path in sorted(builtin_protocol_dir().glob("*.json")):
        raw = json.loads(path.read_text())
        if "realism" in raw:
            with_realism.add(path.stem)
            assert raw["split"] == "test" and raw["realism"] != "ideal", path
    assert with_realism == harder


def test_cli_takes_a_realism_profile():
    import argparse

    from sbgrasp.trials import commands

    parser = argparse.ArgumentParser()
    commands.register(parser.add_subparsers())
    args = parser.parse_args(["trials", "isolated", "--detector", "oracle", "--out", "x", "--realism", "harsh"])
    assert args.realism == "harsh"
    with pytest.raises(SystemExit):
        parser.parse_args(["trials", "isolated", "--detector", "oracle", "--out", "x", "--realism", "bogus"])


# ----------------------------------------------------------------------------- ideal draws nothing


def test_ideal_draws_nothing():
    ideal = R.PROFILES["ideal"]
    assert R.camera_offset(ideal, 3) is None and R.execution_offset(ideal, 3, 0) is None
    assert R.object_draw(ideal, 3, "fork", "fork", "030_fork", 0.8, (0.2, 0.03, 0.02)) is None
    assert R.pad_draw(ideal, 3) is None and R.stereo_parameters(ideal, 463.6) is None
    T = np.eye(4)
    T[:3, 3] = (0.5, 0.0, 0.1)
    assert R.executed_pose(T, R.execution_offset(ideal, 3, 0)) is T
    # level 0 of any profile is the ideal cell
    assert not R.HARSH.with_level(0.0).active and R.camera_offset(R.HARSH.with_level(0.0), 3) is None


# ----------------------------------------------------------------------------- each factor's size


def _norms(offsets):
    t = np.array([o[:3, 3] for o in offsets])
    return t, np.array([R.rotation_angle_deg(o) for o in offsets])


def test_camera_and_execution_offsets_have_the_configured_std():
    cam = [R.camera_offset(R.HARSH, s) for s in SEEDS]
    t, ang = _norms(cam)
    assert np.std(t * 1000, axis=0) == pytest.approx([3.0] * 3, rel=0.15)
    # a rotation vector of per-axis std s has a mean angle of about 1.6 s
    assert np.mean(ang) == pytest.approx(0.6 * np.sqrt(8 / np.pi), rel=0.1)
    exe = [R.execution_offset(R.REALISTIC, 7, a) for a in SEEDS]
    t, ang = _norms(exe)
    assert np.std(t * 1000, axis=0) == pytest.approx([1.0] * 3, rel=0.15)
    assert np.mean(ang) == pytest.approx(0.3 * np.sqrt(8 / np.pi), rel=0.1)


def test_metal_is_more_slippery_than_foam():
    for cfg in (R.REALISTIC, R.HARSH):
        fork = [R.object_draw(cfg, s, "fork", "fork", "030_fork", 0.8, (0.2, 0.03, 0.02)) for s in SEEDS]
        foam = [R.object_draw(cfg, s, "foam_brick", "foam_brick", "061_foam_brick", 1.0, (0.05, 0.05, 0.08))
                for s in SEEDS]
        assert {d.material for d in fork} == {"metal"} and {d.material for d in foam} == {"rubber_foam"}
        assert max(d.friction for d in fork) < min(d.friction for d in foam)
        lo, hi = cfg.objects.friction_metal
        assert lo <= min(d.friction for d in fork) and max(d.friction for d in fork) <= hi
        masses = np.array([d.mass_scale for d in fork])
        assert np.std(masses) == pytest.approx(cfg.objects.mass_rel_std, rel=0.15)
        com = np.array([d.com_offset_m for d in fork]) / np.array([0.2, 0.03, 0.02])
        assert np.std(com, axis=0) == pytest.approx([cfg.objects.com_offset_rel_std] * 3, rel=0.2)


def test_material_classes_from_family_and_ycb_name():
    assert R.material_class("tomato_soup_can", "005_tomato_soup_can") == "metal"
    assert R.material_class("sugar_box") == "cardboard" and R.material_class("wood_block") == "wood"
    assert R.material_class("sponge") == "rubber_foam" and R.material_class("mug") == "glossy_plastic"
    assert R.material_class("fork_v1", "030_fork") == "metal"              # a variant: its YCB name decides
    assert R.material_class("my_soda_can") == "metal"                      # a user import: words of the name
    assert R.material_class("shape_017", "") == "default"                  # nothing known: the default class
    from sbgrasp.catalogue import load_catalogue

    cat = load_catalogue(include_user=False, include_shapes=False)
    canon = {cat.get(n).family for n in cat.names()}
    assert canon <= set(R.FAMILY_MATERIAL) | {"baseball"}, canon - set(R.FAMILY_MATERIAL)


def test_pads_and_compliance_scale_with_the_level():
    full = R.pad_draw(R.HARSH, 5)
    half = R.pad_draw(R.HARSH.with_level(0.5), 5)
    lo, hi = R.HARSH.gripper.pad_friction
    assert lo <= full.friction <= hi and full.stiffness_n_per_m == R.HARSH.gripper.pad_stiffness_n_per_m
    assert half.friction == pytest.approx(1.0 + 0.5 * (full.friction - 1.0))
    assert half.stiffness_n_per_m == pytest.approx(2 * full.stiffness_n_per_m)  # half the compliance
    assert half.damping_n_s_per_m == pytest.approx(np.sqrt(2) * full.damping_n_s_per_m)


# ----------------------------------------------------------------------------- seeding


def test_draws_are_reproducible_per_seed_independent_per_factor_and_paired_across_levels():
    a, b = R.camera_offset(R.REALISTIC, 11), R.camera_offset(R.REALISTIC, 11)
    assert np.array_equal(a, b) and not np.allclose(a, R.camera_offset(R.REALISTIC, 12))
    assert not np.allclose(R.execution_offset(R.REALISTIC, 11, 0), R.execution_offset(R.REALISTIC, 11, 1))
    # turning other factors off does not change a factor's draw
    assert np.array_equal(R.execution_offset(R.REALISTIC.only("execution"), 11, 2),
                          R.execution_offset(R.REALISTIC, 11, 2))
    d1 = R.object_draw(R.REALISTIC, 11, "fork", "fork", "", 0.8, (0.2, 0.03, 0.02))
    assert d1 == R.object_draw(R.REALISTIC.only("objects"), 11, "fork", "fork", "", 0.8, (0.2, 0.03, 0.02))
    assert d1 != R.object_draw(R.REALISTIC, 11, "spoon", "spoon", "", 0.8, (0.2, 0.03, 0.02))  # per object
    # levels scale one draw: a sweep over the level is paired
    half = R.camera_offset(R.REALISTIC.with_level(0.5), 11)
    assert np.allclose(half[:3, 3], 0.5 * a[:3, 3])
    assert R.rotation_angle_deg(half) == pytest.approx(0.5 * R.rotation_angle_deg(a), rel=1e-6)
    # the stream is the trial seed's own child, apart from the cell's other streams
    ss = R.realism_seed_sequence(11, "camera")
    assert ss.entropy == [11, R.REALISM_STREAM, 0] and R.REALISM_STREAM not in (1, 2, 3)


# ----------------------------------------------------------------------------- stereo depth


def _bars(widths_mm, z_table=0.6, z_bar=0.58):
    K = d435_640x360()
    d = np.full((K.height, K.width), z_table, np.float32)
    x = (np.arange(K.width) - K.cx) * z_bar / K.fx
    rows = {}
    for i, w in enumerate(widths_mm):
        v0 = 60 + 80 * i
        d[v0 - 30:v0 + 30, np.abs(x) < w / 2000] = z_bar
        rows[w] = v0
    return K, d, rows


def test_stereo_matching_loses_a_3mm_bar_and_keeps_wide_parts():
    K, d, rows = _bars([3, 20])
    params = R.stereo_parameters(R.REALISTIC, K.fx)
    assert params["window_px"] == 7  # 7 px of the 424 px sensor -> 7.65 px of this image, odd
    out = noise.stereo_matching(d, K, **{k: v for k, v in params.items() if k != "subpixel_px"})
    on = lambda img, w: int((img[rows[w]] < 0.59).sum())  # noqa: E731
    assert on(d, 3) >= 2 and on(out, 3) == 0            # the 3 mm bar is lost into the table
    assert on(out, 20) == on(d, 20)                     # a 20 mm part keeps its width
    edge = out[rows[20]]
    assert np.any((edge > 0.581) & (edge < 0.599))      # flying pixels between bar and table
    # the harsh window (14 px with decimation) loses an 8 mm part too
    K, d, rows = _bars([8])
    harsh = R.stereo_parameters(R.HARSH, K.fx)
    out = noise.stereo_matching(d, K, window_px=harsh["window_px"], flying_pixel_px=0)
    assert on(d, 8) > 0 and on(out, 8) == 0
    # off: the identity
    assert np.array_equal(noise.stereo_matching(d, K, window_px=1, flying_pixel_px=0), d)
    with pytest.raises(ValueError, match="odd"):
        noise.stereo_matching(d, K, window_px=4)


def test_stereo_matching_creates_no_depth_where_there_is_none():
    K, d, _ = _bars([20])
    d[:, :50] = 0.0
    out = noise.stereo_matching(d, K, window_px=7, flying_pixel_px=1)
    assert not np.any(out[:, :50]) and out.dtype == np.float32


def test_min_resolved_width_at_working_distances():
    """The model's smallest resolved part (half the window) at 0.5-0.7 m: 4-6 mm, the D435 range
    where 2 mm wires are lost (docs/guide/realism.md)."""
    s = R.REALISTIC.stereo
    for z, lo, hi in ((0.5, 3.5, 5.0), (0.7, 5.0, 6.5)):
        width_mm = 1000 * (s.window_px / 2) * z / s.stereo_focal_px
        assert lo <= width_mm <= hi


def test_realism_is_recorded_in_the_cell_config():
    d = CellConfig().to_dict()
    assert d["realism"]["profile"] == "ideal" and d["realism"]["camera"]["translation_std_mm"] == 0.0
    # runs recorded before the field existed read as ideal
    old = dict(d)
    del old["realism"]
    assert CellConfig.from_dict(old).realism == R.RealismConfig()
    assert dataclasses.replace(CellConfig(), realism=R.HARSH).to_dict()["realism"]["profile"] == "harsh"
