"""Analytic checks of contacts, widths and minimal friction on primitives of known size."""

from __future__ import annotations

import numpy as np
import open3d as o3d
import pytest

from graspd.core.discretisation import rotation_from_approach
from graspd.core.grasp_set import GraspSet
from graspd.labels.force_closure import (
    MU_EVAL,
    MU_LABEL,
    close_fingers,
    code_to_friction,
    grasp_friction,
    min_friction,
    quantise_friction,
)
from graspd.labels.object_mesh import ObjectMesh

SPHERE_RADIUS = 0.03


@pytest.fixture(scope="module")
def sphere() -> ObjectMesh:
    return ObjectMesh.from_legacy("sphere", o3d.geometry.TriangleMesh.create_sphere(SPHERE_RADIUS, 120))


def box(size: tuple[float, float, float]) -> ObjectMesh:
    m = o3d.geometry.TriangleMesh.create_box(*size)
    m.translate(-np.asarray(size) / 2)
    return ObjectMesh.from_legacy("box", m)


def grasp_through(centre, approach, closing_angle, width=0.1, depth=0.02) -> GraspSet:
    """A grasp whose contact line passes through ``centre`` (translation = centre - depth * approach)."""
    R = rotation_from_approach(np.asarray(approach, dtype=float), closing_angle)[None]
    t = np.asarray(centre, dtype=float)[None] - depth * R[:, :, 0]
    return GraspSet.from_components(t, R, width, depth)


def test_sphere_centre_passes_at_lowest_mu(sphere: ObjectMesh) -> None:
    g = grasp_through([0, 0, 0], [1, 0, 0], 0.0)
    assert grasp_friction(sphere, g, MU_EVAL)[0] == pytest.approx(0.2)
    assert grasp_friction(sphere, g, MU_LABEL)[0] == pytest.approx(0.1)


@pytest.mark.parametrize("mu", [0.25, 0.45, 0.75, 0.95])  # between the levels
def test_sphere_off_centre_needs_the_friction_cone_angle(sphere: ObjectMesh, mu: float) -> None:
    """Closing along y at height z = offset: the normals tilt by asin(offset / R)."""
    offset = SPHERE_RADIUS * mu / np.sqrt(1 + mu**2)
    g = grasp_through([0, 0, offset], [1, 0, 0], 0.0)
    expected_mu = offset / np.sqrt(SPHERE_RADIUS**2 - offset**2)  # tan(asin(offset / R))
    centres = g.translations + g.depths[:, None] * g.approaches
    contacts = close_fingers(sphere, centres, g.closing_axes, 0.1)
    assert contacts.valid[0]
    assert min_friction(contacts, g.closing_axes)[0] == pytest.approx(expected_mu, rel=0.04)
    for levels in (MU_EVAL, MU_LABEL):
        passing = min(m for m in levels if m >= expected_mu)
        assert grasp_friction(sphere, g, levels)[0] == pytest.approx(passing)


def test_box_antipodal_widths_and_mu() -> None:
    b = box((0.04, 0.06, 0.1))
    # Approach along -z onto the top face: angle 0 closes along the box's y (0.06 m),
    # angle pi/2 along its x (0.04 m).
    for angle, extent in ((0.0, 0.06), (np.pi / 2, 0.04)):
        g = grasp_through([0, 0, 0.03], [0, 0, -1], angle)
        centres = g.translations + g.depths[:, None] * g.approaches
        contacts = close_fingers(b, centres, g.closing_axes, 0.1)
        assert contacts.valid[0]
        np.testing.assert_allclose(contacts.offsets[0].sum(), extent, atol=1e-5)
        assert min_friction(contacts, g.closing_axes)[0] < 1e-3
    # Wider than the opening: the fingers start inside the box and meet no surface.
    wide = box((0.12, 0.06, 0.1))
    g = grasp_through([0, 0, 0], [0, 0, -1], np.pi / 2)
    assert grasp_friction(wide, g)[0] == 0.0


def test_grasp_that_closes_on_nothing_is_invalid() -> None:
    b = box((0.04, 0.04, 0.04))
    g = grasp_through([0, 0.2, 0], [1, 0, 0], 0.0)
    assert grasp_friction(b, g)[0] == 0.0
    # Both fingers must meet the surface before the centre: an object beside the centre fails.
    side = grasp_through([0, 0.035, 0], [1, 0, 0], 0.0)  # box occupies y in [-0.055, -0.015]
    assert grasp_friction(b, side)[0] == 0.0


def test_quantise_friction_round_trip() -> None:
    mu = np.array([0.0, 0.1, 0.15, 0.2, 0.99, 1.0, 1.01, np.inf])
    code = quantise_friction(mu, MU_LABEL)
    np.testing.assert_array_equal(code, [1, 1, 2, 2, 10, 10, 0, 0])
    np.testing.assert_allclose(code_to_friction(code, MU_LABEL), [0.1, 0.1, 0.2, 0.2, 1.0, 1.0, 0, 0])
    np.testing.assert_array_equal(quantise_friction(np.array([1.1, 1.3]), MU_EVAL), [6, 0])
