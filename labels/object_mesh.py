"""Object meshes for labelling and evaluation: loading (obj/ply/stl/urdf), hashing, ray casting."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import open3d as o3d
import trimesh

from graspd.core.transforms import transform_points
from graspd.sim_client.objects import urdf_visual

MESH_SUFFIXES = (".obj", ".ply", ".stl", ".off", ".glb")
_GENERIC_STEMS = ("textured", "nontextured", "model", "model_stl", "mesh")


@dataclass(frozen=True)
class ObjectMesh:
    """A triangle mesh in metres, in its object frame, with a ray-casting scene.

    vertices: (V, 3) float64; triangles: (F, 3) int64.
    """

    name: str
    vertices: np.ndarray
    triangles: np.ndarray
    _scene: o3d.t.geometry.RaycastingScene = field(repr=False, compare=False)
    ray_threads: int = 0  # 0 = all cores; parallel workers give each a share

    @classmethod
    def from_arrays(cls, name: str, vertices: np.ndarray, triangles: np.ndarray,
                    ray_threads: int = 0) -> ObjectMesh:
        vertices = np.ascontiguousarray(vertices, dtype=np.float64)
        triangles = np.ascontiguousarray(triangles, dtype=np.int64)
        if len(vertices) < 3 or len(triangles) < 1:
            raise ValueError(f"mesh {name!r} has no triangles")
        if not np.isfinite(vertices).all():
            raise ValueError(f"mesh {name!r} has non-finite vertices")
        if triangles.min() < 0 or triangles.max() >= len(vertices):
            raise ValueError(f"mesh {name!r} has triangle indices out of range")
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(o3d.core.Tensor(vertices.astype(np.float32)),
                            o3d.core.Tensor(triangles.astype(np.uint32)))
        return cls(name, vertices, triangles, scene, ray_threads)

    @classmethod
    def from_legacy(cls, name: str, mesh: o3d.geometry.TriangleMesh) -> ObjectMesh:
        return cls.from_arrays(name, np.asarray(mesh.vertices), np.asarray(mesh.triangles))

    @property
    def sha256(self) -> str:
        """Hash of the geometry (not the file), so one shape in two formats shares a cache."""
        h = hashlib.sha256()
        h.update(np.ascontiguousarray(self.vertices, dtype="<f8").tobytes())
        h.update(np.ascontiguousarray(self.triangles, dtype="<i8").tobytes())
        return h.hexdigest()

    @property
    def bounding_sphere(self) -> tuple[np.ndarray, float]:
        """Centre of the bounding box and the largest vertex distance from it."""
        centre = (self.vertices.min(0) + self.vertices.max(0)) / 2.0
        return centre, float(np.linalg.norm(self.vertices - centre, axis=1).max())

    def legacy(self) -> o3d.geometry.TriangleMesh:
        mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(self.vertices),
                                         o3d.utility.Vector3iVector(self.triangles.astype(np.int32)))
        mesh.compute_triangle_normals()
        return mesh

    def sample_surface(self, n: int, seed: int = 0) -> np.ndarray:
        """n points spread evenly over the surface (Poisson-disk), (n, 3) float32."""
        o3d.utility.random.seed(seed)
        cloud = self.legacy().sample_points_poisson_disk(n, init_factor=5)
        return np.asarray(cloud.points, dtype=np.float32)

    def cast_rays(self, origins: np.ndarray, directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """First hits along rays. origins, directions: (N, 3) (directions unit length).

        Returns: t_hit (N,) float32 (inf on a miss), face normals (N, 3) float32 (outward
        for a consistently oriented mesh; undefined on a miss).
        """
        rays = np.concatenate([origins, directions], axis=-1).astype(np.float32, copy=False)
        out = self._scene.cast_rays(o3d.core.Tensor(np.ascontiguousarray(rays)), nthreads=self.ray_threads)
        return out["t_hit"].numpy(), out["primitive_normals"].numpy()


def load_object_mesh(path: str | Path, scale: float = 1.0, ray_threads: int = 0) -> ObjectMesh:
    """Load a mesh file (metres after ``scale``) or a URDF's first visual mesh with its scale
    and origin, as pybullet would place it."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"mesh file not found: {path}")
    transform = np.eye(4)
    if path.suffix.lower() == ".urdf":
        name = object_name(path)
        path, urdf_scale, transform = urdf_visual(path)
        scale_xyz = np.full(3, urdf_scale * scale)
    else:
        name = object_name(path)
        scale_xyz = np.full(3, scale)
    if path.suffix.lower() not in MESH_SUFFIXES:
        raise ValueError(f"unsupported mesh format {path.suffix!r} (expected one of {MESH_SUFFIXES})")
    # trimesh, not open3d, reads the file: open3d 0.20's OBJ reader silently drops polygon
    # faces (pybullet_data's mug.obj keeps 48 of its 864 triangles).
    try:
        mesh = trimesh.load(str(path), force="mesh", skip_materials=True, process=True)
    except (ValueError, IndexError, KeyError) as err:
        raise ValueError(f"cannot read mesh {path}: {err}") from err
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise ValueError(f"mesh file has no triangles: {path}")
    vertices = np.asarray(mesh.vertices) * scale_xyz
    vertices = transform_points(transform, vertices)
    return ObjectMesh.from_arrays(name, vertices, np.asarray(mesh.faces), ray_threads)


def object_name(path: Path) -> str:
    """The object's name: the file stem, or the object folder for generic stems such as
    YCB's ``<object>/google_16k/textured.obj`` and ``<object>/model.urdf``."""
    if path.stem not in _GENERIC_STEMS:
        return path.stem
    parent = path.parent.parent if path.parent.name == "google_16k" else path.parent
    return parent.name
