"""Object annotation: analytic labels on primitives, collisions against brute force, the file."""

from __future__ import annotations

import numpy as np
import open3d as o3d
import pytest

from graspd.core.discretisation import DEPTHS, bin_rotations
from graspd.labels.annotate_cli import main as annotate_main
from graspd.labels.annotation import AnnotationConfig, ObjectAnnotation, annotate_object
from graspd.labels.object_mesh import ObjectMesh

VIEW, ANGLE = 137, 5  # an arbitrary bin; the test objects are built in its grasp frame
CONFIG = AnnotationConfig(num_points=1)


def in_bin_frame(name: str, mesh: o3d.geometry.TriangleMesh, view: int = VIEW,
                 angle: int = ANGLE) -> ObjectMesh:
    """Place a mesh given in the grasp frame of bin (view, angle) at the origin."""
    R = bin_rotations()[view, angle].astype(np.float64)
    vertices = np.asarray(mesh.vertices) @ R.T
    return ObjectMesh.from_arrays(name, vertices, np.asarray(mesh.triangles))


def test_box_face_grasp_is_antipodal_at_the_known_widths() -> None:
    # In the grasp frame: x in [0, 0.1] (approach into the face x = 0), y +-0.02, z +-0.03.
    box = o3d.geometry.TriangleMesh.create_box(0.1, 0.04, 0.06)
    box.translate((0.0, -0.02, -0.03))
    ann = annotate_object(in_bin_frame("box", box), CONFIG, points=np.zeros((1, 3)))
    # Closing across the 4 cm side: width 4 cm + clearance, lowest mu, no collision, all depths.
    np.testing.assert_allclose(ann.mu[0, VIEW, ANGLE], 0.1)
    np.testing.assert_allclose(ann.width[0, VIEW, ANGLE], 0.05, atol=ann.width_quantum)
    assert not ann.collision[0, VIEW, ANGLE].any()
    # Turned by 90 degrees about the approach: across the 6 cm side.
    np.testing.assert_allclose(ann.mu[0, VIEW, ANGLE + 6], 0.1)
    np.testing.assert_allclose(ann.width[0, VIEW, ANGLE + 6], 0.07, atol=ann.width_quantum)
    assert not ann.collision[0, VIEW, ANGLE + 6].any()
    # Approaching from inside the box (the opposite view) collides at every angle and depth.
    opposite = int(np.argmax(-(bin_rotations()[:, 0, :, 0] @ bin_rotations()[VIEW, ANGLE, :, 0])))
    assert ann.collision[0, opposite].all()


def test_cylinder_side_grasp_follows_the_chord_at_each_depth() -> None:
    r = 0.02
    cyl = o3d.geometry.TriangleMesh.create_cylinder(radius=r, height=0.1, resolution=256, split=1)
    cyl.translate((r, 0.0, 0.0))  # axis along z through (r, 0, 0): the origin is on its side
    ann = annotate_object(in_bin_frame("cylinder", cyl), CONFIG, points=np.zeros((1, 3)))
    for k, depth in enumerate(DEPTHS):
        off_axis = abs(depth - r)
        if off_axis >= r:  # the contact line only touches the cylinder
            assert ann.mu[0, VIEW, ANGLE, k] == 0
            continue
        half_chord = np.sqrt(r**2 - off_axis**2)
        cone = off_axis / half_chord  # tan of the angle between normal and closing axis
        expected_mu = min(m for m in ann.mu_levels if m >= cone - 1e-6)
        assert ann.mu[0, VIEW, ANGLE, k] == pytest.approx(expected_mu), depth
        np.testing.assert_allclose(ann.width[0, VIEW, ANGLE, k], 2 * half_chord + 0.01,
                                   atol=ann.width_quantum)
        assert not ann.collision[0, VIEW, ANGLE, k]


def swept_collision(local: np.ndarray, width: float, depth: float, grow: float) -> bool:
    """Brute force: any surface sample inside the gripper swept along -x, footprint grown by
    ``grow`` (negative shrinks). local: (N, 3) samples in the grasp frame."""
    g = CONFIG.gripper
    x, y, z = local.T
    in_height = np.abs(z) < g.height / 2 + grow
    lane = (np.abs(y) > width / 2 - grow) & (np.abs(y) < width / 2 + g.finger_width + grow)
    fingers = in_height & lane & (x < depth + grow)
    palm = in_height & (np.abs(y) < width / 2 + g.finger_width + grow) & (x < -g.depth_base + grow)
    return bool((fingers | palm).any())


def test_collision_agrees_with_brute_force_on_a_torus() -> None:
    torus = o3d.geometry.TriangleMesh.create_torus(torus_radius=0.04, tube_radius=0.012,
                                                   radial_resolution=60, tubular_resolution=30)
    mesh = ObjectMesh.from_legacy("torus", torus)
    ann = annotate_object(mesh, AnnotationConfig(num_points=12, seed=3))
    o3d.utility.random.seed(0)
    samples = np.asarray(torus.sample_points_uniformly(400_000).points)
    rotations = bin_rotations()
    rng = np.random.default_rng(0)
    pixel = CONFIG.collision_resolution
    checked = {True: 0, False: 0}
    for _ in range(1500):
        p, v, a, k = (rng.integers(n) for n in ann.mu.shape)
        width = ann.width[p, v, a, k] if ann.mu[p, v, a, k] > 0 else CONFIG.gripper.max_width
        local = (samples - ann.points[p]) @ rotations[v, a]
        got = bool(ann.collision[p, v, a, k])
        if swept_collision(local, width, DEPTHS[k], grow=-0.0005):
            assert got, (p, v, a, k)  # a clear collision is never missed
        if got:
            # Grown by the half-pixel margin plus at most one pixel of snapping.
            assert swept_collision(local, width, DEPTHS[k], grow=1.5 * pixel + 0.0005), (p, v, a, k)
        checked[got] += 1
    assert min(checked.values()) > 100  # both outcomes were exercised


def test_save_load_round_trip_and_storage(tmp_path) -> None:
    sphere = ObjectMesh.from_legacy("sphere", o3d.geometry.TriangleMesh.create_sphere(0.025, 40))
    ann = annotate_object(sphere, AnnotationConfig(num_points=30))
    path = tmp_path / "sphere.npz"
    ann.save(path)
    back = ObjectAnnotation.load(path)
    for key in ("points", "mu_code", "width_code", "collision"):
        np.testing.assert_array_equal(getattr(back, key), getattr(ann, key))
    assert back.mu_code.dtype == np.uint8 and back.collision.dtype == bool
    assert back.mesh_sha256 == sphere.sha256 and back.gripper == ann.gripper
    assert back.mu.shape == (30, 300, 12, 4)
    # A sphere of 5 cm is graspable across its centre from every view.
    assert back.valid(max_mu=0.8).any(axis=(0, 2, 3)).mean() > 0.9


def test_cli_writes_then_resumes_from_cache(tmp_path, capsys) -> None:
    mesh_path = tmp_path / "cube.ply"
    cube = o3d.geometry.TriangleMesh.create_box(0.03, 0.03, 0.03)
    o3d.io.write_triangle_mesh(str(mesh_path), cube)
    out = tmp_path / "labels"
    assert annotate_main([str(mesh_path), "--out", str(out), "--points", "20"]) == 0
    written = out / "cube.npz"
    stamp = written.stat().st_mtime_ns
    assert "valid at mu<=0.8" in capsys.readouterr().out
    assert annotate_main([str(mesh_path), "--out", str(out), "--points", "20"]) == 0
    assert "cached" in capsys.readouterr().out and written.stat().st_mtime_ns == stamp
    assert annotate_main([str(tmp_path / "missing.obj"), "--out", str(out)]) == 2
    assert "not found" in capsys.readouterr().err


def test_cli_workers_annotate_the_good_meshes_and_name_the_bad_one(tmp_path, capsys) -> None:
    good, bad = tmp_path / "cube.ply", tmp_path / "broken.ply"
    o3d.io.write_triangle_mesh(str(good), o3d.geometry.TriangleMesh.create_box(0.03, 0.03, 0.03))
    bad.write_text("not a mesh\n")
    out = tmp_path / "labels"
    # Two spawned workers: the bad mesh fails in its worker and the run goes on (exit 1).
    assert annotate_main([str(bad), str(good), "--out", str(out), "--points", "20", "--workers", "2"]) == 1
    captured = capsys.readouterr()
    assert f"grasp-annotate: {bad}: cannot read mesh" in captured.err
    assert "cube: " in captured.out and "valid at mu<=0.8" in captured.out
    assert len(ObjectAnnotation.load(out / "cube.npz").points) == 20
