"""Antipodal test, contact finding and the friction grids against hand-computed cases."""

import numpy as np
import trimesh
import pytest

from sbgrasp.geometry.force_closure import (
    EVAL_MU_GRID, LABEL_MU_GRID, MeshRaycaster, antipodal_min_mu, find_contacts, force_closure, mu_code,
    smallest_passing_mu,
)


def _pair(angle_deg: float):
    """Contacts on x = -+0.02 with outward normals tilted by angle_deg in the x-z plane."""
    a = np.deg2rad(angle_deg)
    c1, c2 = np.array([[-0.02, 0.0, 0.0]]), np.array([[0.02, 0.0, 0.0]])
    n1 = np.array([[-np.cos(a), 0.0, np.sin(a)]])
    n2 = np.array([[np.cos(a), 0.0, np.sin(a)]])
    return c1, n1, c2, n2


def test_box_face_pair_passes_at_low_mu():
    c1, n1, c2, n2 = _pair(0.0)
    assert antipodal_min_mu(c1, n1, c2, n2)[0] == pytest.approx(0.0, abs=1e-12)
    assert force_closure(c1, n1, c2, n2, 0.1)[0]
    assert smallest_passing_mu(antipodal_min_mu(c1, n1, c2, n2), LABEL_MU_GRID)[0] == pytest.approx(0.1)
    assert smallest_passing_mu(antipodal_min_mu(c1, n1, c2, n2), EVAL_MU_GRID)[0] == pytest.approx(0.2)


def test_slanted_pair_fails_low_passes_high():
    # 30 deg between inward normal and the contact line: needs mu >= tan(30) = 0.577
    c1, n1, c2, n2 = _pair(30.0)
    m = antipodal_min_mu(c1, n1, c2, n2)[0]
    assert m == pytest.approx(np.tan(np.deg2rad(30.0)), rel=1e-9)
    assert not force_closure(c1, n1, c2, n2, 0.2)[0]
    assert not force_closure(c1, n1, c2, n2, 0.5)[0]
    assert force_closure(c1, n1, c2, n2, 0.6)[0]
    assert smallest_passing_mu([m], LABEL_MU_GRID)[0] == pytest.approx(0.6)
    assert mu_code([m])[0] == 6
    # 50 deg: tan = 1.19 -> nothing in the label grid (<= 1.0), 1.2 in the evaluation grid
    m50 = antipodal_min_mu(*_pair(50.0))[0]
    assert np.isnan(smallest_passing_mu([m50], LABEL_MU_GRID)[0]) and mu_code([m50])[0] == 0
    assert smallest_passing_mu([m50], EVAL_MU_GRID)[0] == pytest.approx(1.2)


def test_normals_pointing_away_never_pass():
    c1, n1, c2, n2 = _pair(0.0)
    assert np.isinf(antipodal_min_mu(c1, -n1, c2, n2)[0])     # inward normal points away from the other contact
    assert np.isinf(antipodal_min_mu(c1, n1, c1, n2)[0])      # coincident contacts


def test_grid_boundaries_are_inclusive():
    assert smallest_passing_mu([0.3], LABEL_MU_GRID)[0] == pytest.approx(0.3)
    assert smallest_passing_mu([np.tan(np.arctan(0.3))], LABEL_MU_GRID)[0] == pytest.approx(0.3)
    assert smallest_passing_mu([0.30001], LABEL_MU_GRID)[0] == pytest.approx(0.4)
    assert smallest_passing_mu([0.5], EVAL_MU_GRID)[0] == pytest.approx(0.6)


def test_contacts_on_a_box_by_ray_casting():

    box = trimesh.creation.box(extents=(0.04, 0.03, 0.02))
    rc = MeshRaycaster.from_trimesh(box)
    centres = np.array([[0.0, 0.0, 0.0], [0.005, 0.0, 0.0], [0.0, 0.0, 0.05]])
    axes = np.array([[1.0, 0, 0], [1.0, 0, 0], [1.0, 0, 0]])
    con = find_contacts(rc, centres, axes, 0.10)
    assert con["found"].tolist() == [True, True, False]
    np.testing.assert_allclose(con["c1"][0], [-0.02, 0, 0], atol=1e-6)
    np.testing.assert_allclose(con["c2"][0], [0.02, 0, 0], atol=1e-6)
    np.testing.assert_allclose(con["n1"][0], [-1, 0, 0], atol=1e-6)
    assert con["contact_width"][1] == pytest.approx(0.04, abs=1e-6)
    m = antipodal_min_mu(con["c1"][:2], con["n1"][:2], con["c2"][:2], con["n2"][:2])
    np.testing.assert_allclose(m, 0.0, atol=1e-6)
    # a jaw opening narrower than the box starts inside it: no contact
    con = find_contacts(rc, centres[:1], axes[:1], 0.03)
    assert not con["found"][0]
    # off-centre with one jaw inside the box: that jaw only finds an exit
    con = find_contacts(rc, np.array([[0.012, 0.0, 0.0]]), axes[:1], 0.05)
    assert not con["found"][0]
