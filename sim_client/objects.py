"""The object catalogue for synthetic scenes: pybullet_data's random_urdfs, generated primitives,
household objects (sim_client.household, opt-in), YCB.

Splits (after GraspNet-1Billion's seen / similar / novel test splits): "train" and "seen"
draw on one object pool (random_urdfs outside the held-out IDs plus generated primitives,
and household objects outside theirs when asked for) and differ only in their scenes;
"similar" is the held-out random_urdfs (id % 10 == 9), after the held-out household objects
when asked for; "novel" is YCB, read from a folder the caller names (never from the repo).
Every model is a URDF that pybullet loads plus its visual mesh and scale, so the scene
builder, the renderer and the labeller all place the same geometry.
"""

from __future__ import annotations

import functools
import xml.etree.ElementTree as ET
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pybullet_data
import trimesh

from graspd.core.files import write_text_atomic
from graspd.sim_client.household import (
    HOUSEHOLD_DENSITY,
    HOUSEHOLD_FRICTION,
    check_household_name,
    household_meshes,
    household_names,
)

SOURCES = ("random_urdfs", "primitive", "household", "ycb")
SPLITS = ("train", "seen", "similar", "novel")

RANDOM_URDF_COUNT = 1000  # pybullet_data/random_urdfs/000 .. 999
HELD_OUT_MODULUS, HELD_OUT_REMAINDER = 10, 9  # "similar" = IDs with id % 10 == 9

PRIMITIVE_KINDS = ("box", "cylinder", "sphere", "plate", "cube", "rod", "disc")
SMALL_PART_KINDS = ("cube", "rod", "disc")  # grasp widths under 4 cm
# Household shapes the convex primitives lack: necks, thin rims, curved and looped handles
# (YCB's bottles, mugs and bowls, bananas, scissors and padlocks).
SHAPED_KINDS = ("bottle", "cup", "bowl", "arc", "ring")
# What a household table holds that the training objects do not: tall bottles, boxes and cans
# of 8-25 cm (0.1-1.5 kg at the primitives' density), for a non-YCB scene kind of large objects.
LARGE_KINDS = ("bottle", "box", "can")
LARGE_SCENE_POOL = 24  # large objects 0-23 of seed 0 are grasp-sim's "large" scenes; pools take theirs after
# Bump when a generator changes so that caches written by an older one are not reused.
PRIMITIVE_GENERATOR_VERSION = 1
SHAPED_GENERATOR_VERSION = 1
LARGE_GENERATOR_VERSION = 1
HOUSEHOLD_CACHE_VERSION = 1
PRIMITIVE_DENSITY = 600.0  # kg/m^3, between wood and solid plastic: household-object masses
PRIMITIVE_FRICTION = 1.0  # lateral, as pybullet_data's random_urdfs
# Small rolling/spinning friction so that spheres and cylinders come to rest on the table
# instead of rolling out of the workspace for seconds.
PRIMITIVE_ROLLING_FRICTION = 0.001
CYLINDER_SECTIONS = 32
TUBE_SECTIONS = (32, 16)  # along and around the curved tubes (arcs, rings)
SPHERE_SUBDIVISIONS = 3  # 642 vertices: a 4 cm ball is round to 0.1 mm

YCB_URDF = "model.urdf"


@dataclass(frozen=True)
class ObjectModel:
    """One catalogue object.

    urdf: loads in pybullet; mesh: its visual mesh file; scale: the URDF's uniform
    mesh-unit -> metre factor. ``T_link_mesh`` places ``scale * vertex`` in the URDF link frame.
    """

    name: str
    urdf: Path
    mesh: Path
    scale: float
    source: str

    def __post_init__(self) -> None:
        if self.source not in SOURCES:
            raise ValueError(f"ObjectModel.source must be one of {SOURCES}, got {self.source!r}")
        if not self.scale > 0:
            raise ValueError(f"ObjectModel.scale must be positive, got {self.scale!r}")

    @property
    def T_link_mesh(self) -> np.ndarray:  # noqa: N802 - a transform, named like T_world_obj
        """(4, 4) float64: the URDF visual origin, mesh frame (after scale) -> link frame."""
        return urdf_visual(self.urdf)[2].copy()


DEFAULT_PRIMITIVES = 40  # generated primitives in the train / seen pool


def object_set(split: str, *, cache_dir: Path, ycb_dir: Path | None = None,
               num_primitives: int = DEFAULT_PRIMITIVES, num_shaped: int = 0, num_large: int = 0,
               num_household: int = 0, seed: int = 0, limit: int | None = None) -> list[ObjectModel]:
    """The objects of one split, in a fixed order; ``limit`` keeps the first ``limit``.

    "train"/"seen": held-in random_urdfs interleaved with the generated objects
    (``num_primitives`` primitives interleaved with ``num_shaped`` shaped objects, then with
    ``num_large`` large objects, all made in ``cache_dir`` from ``seed`` (the large ones from
    index LARGE_SCENE_POOL on, so grasp-sim's large scenes stay unseen), then the first
    ``num_household`` held-in household objects interleaved with those), so that a small
    limit still holds every source and a pool without shaped, large or household objects is
    the same as before they existed; "similar": the
    first ``num_household`` held-out household objects, then the held-out random_urdfs (a
    limit of ``num_household`` keeps the household objects alone); "novel": the YCB objects
    in ``ycb_dir``. Household meshes are written into ``cache_dir`` too.
    """
    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}: expected one of {SPLITS}")
    if min(num_primitives, num_shaped, num_large, num_household) < 0:
        raise ValueError("num_primitives, num_shaped, num_large and num_household must be >= 0, "
                         f"got {num_primitives}, {num_shaped}, {num_large} and {num_household}")
    if limit is not None and limit < 0:
        raise ValueError(f"limit must be >= 0 or None, got {limit}")
    if split == "novel":
        if num_household:
            raise ValueError(f"split 'novel' is YCB alone: num_household must be 0, got {num_household}")
        return ycb_models(ycb_dir)[:limit]
    household = household_names(split)
    if num_household > len(household):
        raise ValueError(f"num_household is {num_household}, but split {split!r} has "
                         f"{len(household)} household objects")
    household_entries = [("household", name) for name in household[:num_household]]
    if split == "similar":
        entries = (household_entries + [("random", i) for i in random_urdf_ids("similar")])[:limit]
    else:
        # Interleave lazily: with a limit only the generated objects that are used get made.
        generated = _interleave([("primitive", i) for i in range(num_primitives)],
                                [("shaped", i) for i in range(num_shaped)])
        generated = _interleave(generated, [("large", LARGE_SCENE_POOL + i) for i in range(num_large)])
        generated = _interleave(generated, household_entries)
        entries = _interleave([("random", i) for i in random_urdf_ids("train")], generated)[:limit]
    make = {"random": random_urdf_model,
            "primitive": lambda i: primitive_model(i, cache_dir=Path(cache_dir), seed=seed),
            "shaped": lambda i: shaped_model(i, cache_dir=Path(cache_dir), seed=seed),
            "large": lambda i: large_model(i, cache_dir=Path(cache_dir), seed=seed),
            "household": lambda name: household_model(name, cache_dir=Path(cache_dir))}
    return [make[kind](key) for kind, key in entries]


def _interleave(a: list, b: list) -> list:
    n = min(len(a), len(b))
    mixed = [x for pair in zip(a[:n], b[:n], strict=True) for x in pair]
    return mixed + a[n:] + b[n:]


# -- random_urdfs ------------------------------------------------------------------------
def random_urdf_ids(split: str) -> list[int]:
    """IDs of pybullet_data's random_urdfs in a split: "train"/"seen" or "similar" (held out)."""
    if split not in ("train", "seen", "similar"):
        raise ValueError(f"random_urdfs have no split {split!r}: expected 'train', 'seen' or 'similar'")
    held_out = split == "similar"
    return [i for i in range(RANDOM_URDF_COUNT) if (i % HELD_OUT_MODULUS == HELD_OUT_REMAINDER) == held_out]


def random_urdf_model(index: int) -> ObjectModel:
    """random_urdfs/NNN/NNN.urdf, with the mesh scale read from its visual element (0.015)."""
    urdf = Path(pybullet_data.getDataPath()) / "random_urdfs" / f"{index:03d}" / f"{index:03d}.urdf"
    if not urdf.is_file():
        raise FileNotFoundError(f"pybullet_data has no random_urdfs object {index:03d}: {urdf}")
    mesh, scale, _ = urdf_visual(urdf)
    return ObjectModel(f"random_urdf_{index:03d}", urdf, mesh, scale, "random_urdfs")


# -- YCB ---------------------------------------------------------------------------------
def ycb_models(ycb_dir: Path | None) -> list[ObjectModel]:
    """Every <ycb_dir>/<name>/model.urdf, sorted by name (visual google_16k/textured.obj)."""
    if ycb_dir is None:
        raise ValueError("split 'novel' needs the YCB directory (<dir>/<name>/model.urdf): ycb_dir is None")
    ycb_dir = Path(ycb_dir)
    if not ycb_dir.is_dir():
        raise FileNotFoundError(f"YCB directory not found: {ycb_dir}")
    models = []
    for urdf in sorted(ycb_dir.glob(f"*/{YCB_URDF}")):
        mesh, scale, _ = urdf_visual(urdf)
        models.append(ObjectModel(urdf.parent.name, urdf, mesh, scale, "ycb"))
    if not models:
        raise FileNotFoundError(f"no YCB objects (<name>/{YCB_URDF}) in {ycb_dir}")
    return models


# -- URDF visual element -----------------------------------------------------------------
@functools.lru_cache(maxsize=4096)
def urdf_visual(urdf: Path) -> tuple[Path, float, np.ndarray]:
    """The first visual mesh of a URDF: (mesh path, uniform scale, (4, 4) float64 T_link_mesh).

    Cached (objects are read once per process); callers must not modify the array.
    """
    root = ET.parse(urdf).getroot()
    visual = root.find(".//link/visual")
    mesh = None if visual is None else visual.find("geometry/mesh")
    if mesh is None or "filename" not in mesh.attrib:
        raise ValueError(f"URDF has no visual mesh: {urdf}")
    scale_xyz = [float(s) for s in mesh.attrib.get("scale", "1 1 1").split()]
    if len(scale_xyz) != 3 or not np.allclose(scale_xyz, scale_xyz[0]):
        raise ValueError(f"URDF visual mesh scale must be uniform, got {scale_xyz} in {urdf}")
    T = np.eye(4)
    origin = visual.find("origin")
    if origin is not None:
        T[:3, :3] = rotation_from_rpy(*(float(v) for v in origin.attrib.get("rpy", "0 0 0").split()))
        T[:3, 3] = [float(v) for v in origin.attrib.get("xyz", "0 0 0").split()]
    T.setflags(write=False)
    filename = mesh.attrib["filename"].removeprefix("package://")
    return (urdf.parent / filename).resolve(), scale_xyz[0], T


def rotation_from_rpy(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """URDF fixed-axis roll-pitch-yaw: R = Rz(yaw) @ Ry(pitch) @ Rx(roll)."""
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx


# -- generated primitives ----------------------------------------------------------------
def _cycled(kinds: tuple[str, ...], index: int) -> str:
    """Kinds cycle with the index, so any prefix of a generator's objects mixes them evenly."""
    return kinds[index % len(kinds)]


def primitive_model(index: int, *, cache_dir: Path, seed: int = 0) -> ObjectModel:
    """Primitive ``index`` of ``seed``: prim_<kind>_<index:04d>.{obj,urdf} in the cache, made once.

    The shape depends on (seed, index) alone, so a primitive is the same whatever the
    number of primitives asked for. Mesh units are metres (scale 1), centred on the centre
    of mass; cylinders and discs stand along z, rods lie along x.
    """
    kind = _cycled(PRIMITIVE_KINDS, index)
    return _generated_model(f"prim_{kind}_{index:04d}",
                            Path(cache_dir) / f"primitives_v{PRIMITIVE_GENERATOR_VERSION}_seed{seed}",
                            lambda: _random_body([seed, index], lambda rng: _primitive_mesh(kind, rng)))


def shaped_model(index: int, *, cache_dir: Path, seed: int = 0) -> ObjectModel:
    """Shaped object ``index`` of ``seed``: shaped_<kind>_<index:04d>.{obj,urdf}, made once;
    like ``primitive_model`` (metres, centred on the centre of mass, source "primitive"), from
    a random stream of its own. Bottles, cups and bowls stand along z; arcs and rings lie in
    the xy plane. pybullet simulates a mesh as its convex hull, so the cups' and bowls'
    openings and the rings' holes are closed in the physics (objects can rest on them), as
    for the random_urdfs' concavities; labels and rendering use the mesh itself."""
    kind = _cycled(SHAPED_KINDS, index)
    return _generated_model(f"shaped_{kind}_{index:04d}",
                            Path(cache_dir) / f"shaped_v{SHAPED_GENERATOR_VERSION}_seed{seed}",
                            lambda: _random_body([seed, index, 1], lambda rng: _shaped_mesh(kind, rng)))


def large_model(index: int, *, cache_dir: Path, seed: int = 0) -> ObjectModel:
    """Large object ``index`` of ``seed``: large_<kind>_<index:04d>.{obj,urdf}, made once; like
    ``primitive_model`` (metres, centred on the centre of mass, source "primitive", the
    primitives' density), from a random stream of its own. Standing along z: bottles 14-25 cm
    with a shoulder and a neck, boxes 12-22 cm tall and 4-7 cm thin, cans 8-15 cm; each has a
    side under the Panda's 8 cm stroke, as YCB's bleach bottle, sugar box and meat can do."""
    kind = _cycled(LARGE_KINDS, index)
    return _generated_model(f"large_{kind}_{index:04d}",
                            Path(cache_dir) / f"large_v{LARGE_GENERATOR_VERSION}_seed{seed}",
                            lambda: _random_body([seed, index, 2], lambda rng: _large_mesh(kind, rng)))


def household_model(name: str, *, cache_dir: Path) -> ObjectModel:
    """Household object ``name`` (sim_client.household): household_<name>.obj, its convex
    pieces household_<name>_convex_KK.obj and household_<name>.urdf in the cache, made once
    from the installed package. The mesh frame is object_sim's (metres, z up, not centred);
    pybullet collides with the convex pieces, so a mug's opening and handle stay open in
    the physics; mass and inertia are theirs at HOUSEHOLD_DENSITY, as in object_sim's MuJoCo
    model. ValueError for an object left out of the catalogue (a YCB category, ...)."""
    check_household_name(name)
    return _generated_model(f"household_{name}", Path(cache_dir) / f"household_v{HOUSEHOLD_CACHE_VERSION}",
                            lambda: _household_body(name), source="household")


@dataclass(frozen=True)
class _Body:
    """What a generated model's files are written from: its visual mesh (also the collision
    shape unless convex pieces are given), colour and material."""

    visual: trimesh.Trimesh
    colour: np.ndarray  # (3,) rgb in [0, 1]
    convex_pieces: tuple[trimesh.Trimesh, ...] = ()
    density: float = PRIMITIVE_DENSITY
    friction: float = PRIMITIVE_FRICTION


def _random_body(rng_key: list[int], make_mesh: Callable[[np.random.Generator], trimesh.Trimesh]) -> _Body:
    rng = np.random.default_rng(rng_key)
    mesh = make_mesh(rng)
    return _Body(mesh, rng.uniform(0.15, 0.95, 3))


def _household_body(name: str) -> _Body:
    meshes = household_meshes(name)
    return _Body(meshes.visual, np.asarray(meshes.rgba[:3]), meshes.convex_pieces,
                 HOUSEHOLD_DENSITY, HOUSEHOLD_FRICTION)


def _generated_model(name: str, folder: Path, make_body: Callable[[], _Body],
                     source: str = "primitive") -> ObjectModel:
    mesh_path, urdf_path = folder / f"{name}.obj", folder / f"{name}.urdf"
    # The URDF is written last, so its presence means the files are complete.
    if not (urdf_path.is_file() and mesh_path.is_file()):
        body = make_body()
        folder.mkdir(parents=True, exist_ok=True)
        write_text_atomic(mesh_path, body.visual.export(file_type="obj"))
        collision_files = [mesh_path.name]
        if body.convex_pieces:
            collision_files = [f"{name}_convex_{k:02d}.obj" for k in range(len(body.convex_pieces))]
            for file, piece in zip(collision_files, body.convex_pieces, strict=True):
                write_text_atomic(folder / file, piece.export(file_type="obj"))
        write_text_atomic(urdf_path, _object_urdf(name, body, mesh_path.name, collision_files))
    return ObjectModel(name, urdf_path, mesh_path, 1.0, source)


def _primitive_mesh(kind: str, rng: np.random.Generator) -> trimesh.Trimesh:
    """A watertight primitive, metres, extents within 1 to 12 cm."""
    u = rng.uniform
    if kind == "box":
        extents = [u(0.02, 0.08), u(0.02, 0.08), u(0.03, 0.12)]
        return trimesh.creation.box(extents=rng.permutation(extents))
    if kind == "cylinder":
        return _cylinder(u(0.015, 0.04), u(0.03, 0.12))
    if kind == "sphere":
        return trimesh.creation.icosphere(subdivisions=SPHERE_SUBDIVISIONS, radius=u(0.015, 0.04))
    if kind == "plate":
        return trimesh.creation.box(extents=[u(0.05, 0.12), u(0.05, 0.12), u(0.01, 0.02)])
    if kind == "cube":
        return trimesh.creation.box(extents=np.full(3, u(0.01, 0.03)))
    if kind == "rod":
        rod = _cylinder(u(0.005, 0.01), u(0.04, 0.12))
        rod.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [0.0, 1.0, 0.0]))
        return rod
    if kind == "disc":
        return _cylinder(u(0.005, 0.015), u(0.01, 0.03))
    raise ValueError(f"unknown primitive kind {kind!r}: expected one of {PRIMITIVE_KINDS}")


def _shaped_mesh(kind: str, rng: np.random.Generator) -> trimesh.Trimesh:
    """A watertight shaped object, metres, centred on its centre of mass, at most 23 cm long;
    walls 3-6 mm thick measured across (a flared bowl's are thinner along their normal),
    ring tubes 6-16 mm across: small-scale grasps."""
    u = rng.uniform
    if kind == "bottle":
        mesh = _bottle(rng, radius=(0.02, 0.04), body=(0.08, 0.18), neck=(0.008, 0.015),
                       shoulder=(0.6, 0.8), cap=(0.02, 0.05), rise=(0.01, 0.03))
    elif kind in ("cup", "bowl"):  # open top, thin wall; a bowl flares from a narrow foot
        wall, base = u(0.003, 0.006), u(0.004, 0.008)
        if kind == "cup":
            foot = rim = u(0.03, 0.045)
            height = u(0.06, 0.12)
        else:
            foot, rim, height = u(0.025, 0.04), u(0.05, 0.08), u(0.03, 0.06)
        mesh = _lathe([(0, 0), (foot, 0), (rim, height), (rim - wall, height), (foot - wall, base),
                       (0, base)])
    elif kind == "arc":  # a curved tube thinning towards its ends, like a banana
        mesh = _arc_tube(bend=u(0.06, 0.12), angle=u(0.6, 1.6), radius=u(0.01, 0.02))
    elif kind == "ring":  # a loop of thin tube: handles, shackles
        mesh = trimesh.creation.torus(major_radius=u(0.02, 0.04), minor_radius=u(0.003, 0.008),
                                      major_sections=TUBE_SECTIONS[0], minor_sections=TUBE_SECTIONS[1])
    else:
        raise ValueError(f"unknown shaped kind {kind!r}: expected one of {SHAPED_KINDS}")
    mesh.apply_translation(-mesh.center_mass)
    return mesh


def _large_mesh(kind: str, rng: np.random.Generator) -> trimesh.Trimesh:
    """A watertight large object, metres, centred on its centre of mass (``large_model``)."""
    u = rng.uniform
    if kind == "bottle":
        mesh = _bottle(rng, radius=(0.03, 0.04), body=(0.11, 0.19), neck=(0.012, 0.02),
                       shoulder=(0.7, 0.85), cap=(0.03, 0.06), rise=(0.02, 0.04))
    elif kind == "box":
        mesh = trimesh.creation.box(extents=[u(0.04, 0.07), u(0.09, 0.16), u(0.12, 0.22)])
    elif kind == "can":
        mesh = _cylinder(u(0.03, 0.038), u(0.08, 0.15))
    else:
        raise ValueError(f"unknown large kind {kind!r}: expected one of {LARGE_KINDS}")
    mesh.apply_translation(-mesh.center_mass)
    return mesh


def _bottle(rng: np.random.Generator, radius: tuple[float, float], body: tuple[float, float],
            neck: tuple[float, float], shoulder: tuple[float, float], cap: tuple[float, float],
            rise: tuple[float, float]) -> trimesh.Trimesh:
    """A lathed bottle, each size drawn uniformly from its (low, high) range in metres: a body of
    ``radius``, its shoulder at a ``shoulder`` share of the ``body`` height, narrowing over
    ``rise`` to a ``neck`` that ends ``cap`` above the body (drawn in this order: the shaped
    objects' caches depend on it)."""
    u = rng.uniform
    r, height = u(*radius), u(*body)
    n, s = u(*neck), height * u(*shoulder)
    top = height + u(*cap)
    return _lathe([(0, 0), (r, 0), (r, s), (n, s + u(*rise)), (n, top), (0, top)])


def _lathe(profile: list[tuple[float, float]]) -> trimesh.Trimesh:
    """The solid of revolution about z of a closed (radius, z) profile from axis to axis."""
    mesh = trimesh.creation.revolve(np.asarray(profile, dtype=np.float64), sections=CYLINDER_SECTIONS)
    if mesh.volume < 0:  # the profile's winding decides the faces' orientation
        mesh.invert()
    return mesh


def _arc_tube(bend: float, angle: float, radius: float) -> trimesh.Trimesh:
    """A closed tube along a circular arc of radius ``bend`` in the xy plane, ``radius`` at
    its middle and half that at its capped ends."""
    along, around = TUBE_SECTIONS
    theta = np.linspace(-angle / 2, angle / 2, along)
    s = np.linspace(-1.0, 1.0, along)
    rho = radius * (1.0 - 0.5 * s**2)
    alpha = np.linspace(0.0, 2 * np.pi, around, endpoint=False)
    normal = np.stack([np.cos(theta), np.sin(theta), np.zeros(along)], axis=1)
    centre = bend * normal
    rings = (centre[:, None, :] + rho[:, None, None] * (np.cos(alpha)[None, :, None] * normal[:, None, :]
             + np.sin(alpha)[None, :, None] * np.array([0.0, 0.0, 1.0])))
    vertices = np.concatenate([rings.reshape(-1, 3), centre[[0, -1]]])
    i, j = np.meshgrid(np.arange(along - 1), np.arange(around), indexing="ij")
    a, b = i * around + j, i * around + (j + 1) % around
    c, d = a + around, b + around
    sides = np.concatenate([np.stack([a, b, d], -1).reshape(-1, 3), np.stack([a, d, c], -1).reshape(-1, 3)])
    first, last = along * around, along * around + 1
    ring0, ring1 = np.arange(around), (along - 1) * around + np.arange(around)
    caps = np.concatenate([np.stack([np.full(around, first), np.roll(ring0, -1), ring0], 1),
                           np.stack([np.full(around, last), ring1, np.roll(ring1, -1)], 1)])
    mesh = trimesh.Trimesh(vertices, np.concatenate([sides, caps]), process=True)
    trimesh.repair.fix_normals(mesh)
    return mesh


def _cylinder(radius: float, height: float) -> trimesh.Trimesh:
    return trimesh.creation.cylinder(radius=radius, height=height, sections=CYLINDER_SECTIONS)


def _object_urdf(name: str, body: _Body, mesh_file: str, collision_files: list[str]) -> str:
    """URDF text: mass = density x volume of the collision shapes (a sum over convex pieces,
    as MuJoCo sums its geoms), their inertia tensor, the body's friction."""
    pieces = body.convex_pieces or (body.visual,)
    mass_mesh = trimesh.util.concatenate(list(pieces))
    mass_mesh.density = body.density
    com = mass_mesh.center_mass
    inertia = mass_mesh.moment_inertia  # about the centre of mass, kg m^2
    geometry = f'<geometry><mesh filename="{mesh_file}" scale="1 1 1"/></geometry>'
    collisions = "\n".join(f"""    <collision>
      <origin rpy="0 0 0" xyz="0 0 0"/>
      <geometry><mesh filename="{file}" scale="1 1 1"/></geometry>
    </collision>""" for file in collision_files)
    r, g, b = body.colour
    return f"""<?xml version="1.0"?>
<robot name="{name}">
  <link name="{name}">
    <contact>
      <lateral_friction value="{body.friction}"/>
      <rolling_friction value="{PRIMITIVE_ROLLING_FRICTION}"/>
      <spinning_friction value="{PRIMITIVE_ROLLING_FRICTION}"/>
    </contact>
    <inertial>
      <origin rpy="0 0 0" xyz="{com[0]:.9g} {com[1]:.9g} {com[2]:.9g}"/>
      <mass value="{mass_mesh.mass:.9g}"/>
      <inertia ixx="{inertia[0, 0]:.9g}" ixy="{inertia[0, 1]:.9g}" ixz="{inertia[0, 2]:.9g}"
               iyy="{inertia[1, 1]:.9g}" iyz="{inertia[1, 2]:.9g}" izz="{inertia[2, 2]:.9g}"/>
    </inertial>
    <visual>
      <origin rpy="0 0 0" xyz="0 0 0"/>
      {geometry}
      <material name="{name}_colour"><color rgba="{r:.3f} {g:.3f} {b:.3f} 1"/></material>
    </visual>
{collisions}
  </link>
</robot>
"""
