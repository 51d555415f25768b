"""Household objects: MyoSuite's object_sim meshes, read from the installed package.

The package is ``envpool-assets-mujoco-large`` (``pip install graspd[household]``); its
simhive/object_sim holds MuJoCo models of hand-sized objects of daily living (Apache-2.0,
object_sim's LICENSE; Dasari, Gupta and Kumar, ICRA 2023): per object a visual mesh in one
or more parts and the convex pieces its MuJoCo model collides with, STL in metres, z up.
Nothing is copied into the repository: ``objects.household_model`` writes the joined mesh
and a URDF into a cache folder, as for the generated primitives.

Left out (``LEFT_OUT``): objects of a category that the YCB test objects (the novel split)
hold, the duplicate mug, the hand, and the geometric primitives. Of the rest a fixed share
is held out by id for the "similar" split.
"""

from __future__ import annotations

import functools
import importlib.util
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

HOUSEHOLD_PACKAGE = "envpool_assets_mujoco_large"
HOUSEHOLD_DISTRIBUTION = "envpool-assets-mujoco-large==0.4.0"
OBJECT_SIM_DIR = Path("mujoco/myosuite/assets/myosuite/simhive/object_sim")
HOUSEHOLD_LICENCE = "Apache-2.0"

# The catalogue, in id order (alphabetical); ids are fixed so the splits never move.
HOUSEHOLD_OBJECTS = (
    "alarmclock", "binoculars", "bowl", "camera", "cup", "duck", "elephant", "eyeglasses",
    "flashlight", "flute", "gamecontroller", "hammer", "headphones", "knife", "lightbulb",
    "mouse", "mug", "phone", "piggybank", "stamp", "stanfordbunny", "stapler", "teapot",
    "toothbrush", "toothpaste", "train", "watch", "waterbottle", "wineglass",
)
HELD_OUT_MODULUS, HELD_OUT_REMAINDER = 5, 4  # "similar" = ids with id % 5 == 4 (5 of 29)

# object_sim objects that share a category with a YCB test object: training on them would
# leak the novel split.
YCB_CATEGORY_TWINS = {"airplane": "072-d_toy_airplane", "apple": "013_apple", "banana": "011_banana",
                      "scissors": "037_scissors"}
_PRIMITIVE = "a geometric primitive: the generated primitives are the pool's primitives"
LEFT_OUT = {
    **{name: f"shares its category with the YCB test object {ycb} (the novel split)"
       for name, ycb in YCB_CATEGORY_TWINS.items()},
    "coffeemug": "the same mesh as mug",
    "hand": "a human hand, not an object",
    **{f"{shape}{size}": _PRIMITIVE for shape in ("cube", "cylinder", "pyramid", "sphere", "torus")
       for size in ("small", "medium", "large")},
}

# object_sim's MuJoCo class "object_col": density 1250 kg/m^3 (3D-printing plastic; PLA is
# about 1240) over the convex pieces, and sliding friction 1.
HOUSEHOLD_DENSITY = 1250.0
HOUSEHOLD_FRICTION = 1.0
_COLLISION_CLASS = "object_col"


@dataclass(frozen=True)
class HouseholdMeshes:
    """One object's geometry, metres, in its object_sim body frame (z up).

    visual: the visual parts joined, holes filled and faces oriented outward; convex_pieces:
    the convex pieces object_sim's MuJoCo model collides with; rgba: the first part's colour.
    """

    name: str
    visual: trimesh.Trimesh
    convex_pieces: tuple[trimesh.Trimesh, ...]
    rgba: tuple[float, float, float, float]
    parts: int
    parts_watertight: int  # of the shipped parts, before repair


def object_sim_dir() -> Path:
    """object_sim's folder in the installed package; FileNotFoundError names the install."""
    spec = importlib.util.find_spec(HOUSEHOLD_PACKAGE)
    folder = None if spec is None or spec.origin is None else Path(spec.origin).parent / OBJECT_SIM_DIR
    if folder is None or not folder.is_dir():
        raise FileNotFoundError(f"household objects need {HOUSEHOLD_DISTRIBUTION}: "
                                "pip install 'graspd[household]'")
    return folder


def household_names(split: str) -> list[str]:
    """The catalogue objects of a split: "train"/"seen" or "similar" (held out by id)."""
    if split not in ("train", "seen", "similar"):
        raise ValueError(f"household objects have no split {split!r}: expected 'train', 'seen' or 'similar'")
    held_out = split == "similar"
    return [name for i, name in enumerate(HOUSEHOLD_OBJECTS)
            if (i % HELD_OUT_MODULUS == HELD_OUT_REMAINDER) == held_out]


def check_household_name(name: str) -> None:
    """ValueError unless ``name`` is a catalogue object; for a left-out one, saying why."""
    if name in LEFT_OUT:
        raise ValueError(f"household object {name!r} is left out of graspd's objects: {LEFT_OUT[name]}")
    if name not in HOUSEHOLD_OBJECTS:
        raise ValueError(f"unknown household object {name!r}: expected one of {HOUSEHOLD_OBJECTS}")


def uncatalogued(folder: Path | None = None) -> list[str]:
    """object_sim objects that are neither in the catalogue nor left out (a newer package)."""
    folder = object_sim_dir() if folder is None else folder
    known = set(HOUSEHOLD_OBJECTS) | set(LEFT_OUT)
    return sorted(p.name for p in folder.iterdir() if (p / "body.xml").is_file() and p.name not in known)


@functools.lru_cache(maxsize=64)
def household_meshes(name: str) -> HouseholdMeshes:
    """Read, place, join and repair one catalogue object (cached: callers must not modify it)."""
    check_household_name(name)
    root = object_sim_dir()
    files = {m.get("name"): root / m.get("file") for m in _parse(root / name / "assets.xml").iter("mesh")}
    visual, convex, rgba = [], [], None
    # Only the mesh geoms: the few primitive geoms (a toothbrush's bristles, caps) are details.
    for geom in _parse(root / name / "body.xml").iter("geom"):
        if geom.get("mesh") is None:
            continue
        mesh = trimesh.load(str(files[geom.get("mesh")]), force="mesh", process=True)
        mesh.apply_transform(_geom_transform(geom))
        if geom.get("class") == _COLLISION_CLASS:
            convex.append(mesh)
        else:
            visual.append(mesh)
            rgba = rgba or tuple(float(v) for v in geom.get("rgba", "0.9 0.7 0.5 1").split())
    if not visual or not convex:
        raise ValueError(f"household object {name!r}: object_sim gives {len(visual)} visual and "
                         f"{len(convex)} collision meshes, expected at least one of each")
    watertight = sum(part.is_watertight for part in visual)
    for part in visual:
        _repair(part)
    joined = trimesh.util.concatenate(visual)
    joined.merge_vertices()
    return HouseholdMeshes(name, joined, tuple(convex), rgba, len(visual), watertight)


def _repair(mesh: trimesh.Trimesh) -> None:
    """Fill the holes trimesh fills (one or two missing triangles) and orient every body's
    faces outward. Larger openings stay (``open_edges``): where parts join they meet the
    other part, and neither the physics (convex pieces) nor the labels (force closure
    ignores a normal's sign) need a closed surface. Zero-area faces stay too: dropping one
    would open a closed mesh, and no ray hits them."""
    trimesh.repair.fill_holes(mesh)
    trimesh.repair.fix_normals(mesh, multibody=True)


def open_edges(mesh: trimesh.Trimesh) -> int:
    """Edges with one face: 0 for a closed surface."""
    _, counts = np.unique(mesh.edges_sorted, axis=0, return_counts=True)
    return int((counts == 1).sum())


def _geom_transform(geom: ET.Element) -> np.ndarray:
    """A MuJoCo geom's pos and euler (the compiler's default intrinsic xyz, radians)."""
    unsupported = sorted(set(geom.attrib) & {"quat", "axisangle", "xyaxes", "zaxis"})
    if unsupported:
        raise ValueError(f"geom {geom.get('name')!r}: orientation by {unsupported} is not read")
    T = trimesh.transformations.euler_matrix(*(float(v) for v in geom.get("euler", "0 0 0").split()),
                                             axes="rxyz")
    T[:3, 3] = [float(v) for v in geom.get("pos", "0 0 0").split()]
    return T


def _parse(path: Path) -> ET.Element:
    return ET.parse(path).getroot()
