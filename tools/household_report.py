"""The household objects' mesh report: what was kept, what was left out and why, each kept
object's mesh (parts, watertight before / after repair, size, mass) and its labels.

    python tools/household_report.py --labels data/train-household/objects data/similar-household/objects \
        --out docs/results/household/mesh_report.md

Labels are read from annotation folders (``<dir>/household_<name>.npz``, as grasp-datagen
writes them); an object without one shows no label count.
"""

from __future__ import annotations

import argparse
import importlib.metadata
import sys
import tempfile
import xml.etree.ElementTree as ET
from pathlib import Path

from graspd.labels.annotation import GRASPNESS_MAX_MU, ObjectAnnotation
from graspd.sim_client.household import (
    HOUSEHOLD_DENSITY,
    HOUSEHOLD_DISTRIBUTION,
    HOUSEHOLD_LICENCE,
    HOUSEHOLD_OBJECTS,
    LEFT_OUT,
    household_meshes,
    household_names,
    object_sim_dir,
    open_edges,
    uncatalogued,
)
from graspd.sim_client.objects import household_model


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--labels", type=Path, nargs="*", default=[], help="annotation folders")
    parser.add_argument("--out", type=Path, required=True, help="the markdown report")
    args = parser.parse_args(argv)
    text = report(args.labels)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)
    print(text)
    return 0


def report(label_dirs: list[Path]) -> str:
    package = HOUSEHOLD_DISTRIBUTION.split("==")[0]
    lines = ["# Household objects: mesh report\n",
             f"Source: {package} {importlib.metadata.version(package)}, MyoSuite's simhive/object_sim "
             f"({HOUSEHOLD_LICENCE}, the folder's LICENSE), {len(list(_object_folders()))} objects. "
             f"Mass = {HOUSEHOLD_DENSITY:g} kg/m^3 x the volume of object_sim's convex collision pieces "
             "(its MuJoCo class object_col; overlapping pieces count twice, as in MuJoCo). "
             f"Labels: valid grasps (force closure at mu <= {GRASPNESS_MAX_MU}, collision-free) "
             "of the grasp-datagen annotation; graspable points: label points with at least one. "
             "Open edges: edges of one face (holes left after repair); a mesh with none that is still "
             "not watertight has edges of three or more faces (where joined parts or shells meet).\n",
             "| id | object | split | parts | watertight shipped | watertight repaired | open edges | faces "
             "| size (cm) | convex pieces | mass (g) | label points | valid grasps | graspable points |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    similar = set(household_names("similar"))
    with tempfile.TemporaryDirectory() as cache:
        for i, name in enumerate(HOUSEHOLD_OBJECTS):
            meshes = household_meshes(name)
            mass = float(ET.parse(household_model(name, cache_dir=Path(cache)).urdf).getroot()
                         .find(".//inertial/mass").get("value"))
            size = " x ".join(f"{100 * e:.1f}" for e in meshes.visual.extents)
            labels = _labels(name, label_dirs)
            lines.append(f"| {i} | {name} | {'similar' if name in similar else 'train'} | {meshes.parts} "
                         f"| {meshes.parts_watertight}/{meshes.parts} | {_yes(meshes.visual.is_watertight)} "
                         f"| {open_edges(meshes.visual)} | {len(meshes.visual.faces)} | {size} "
                         f"| {len(meshes.convex_pieces)} | {1000 * mass:.0f} | {labels} |")
    lines += ["\nLeft out:\n", "| object | why |", "|---|---|"]
    lines += [f"| {name} | {LEFT_OUT[name]} |" for name in sorted(LEFT_OUT)]
    lines += [f"| {name} | not in the catalogue (a newer package?) |" for name in uncatalogued()]
    return "\n".join(lines) + "\n"


def _object_folders():
    return (p for p in object_sim_dir().iterdir() if (p / "body.xml").is_file())


def _labels(name: str, label_dirs: list[Path]) -> str:
    for folder in label_dirs:
        path = folder / f"household_{name}.npz"
        if path.is_file():
            valid = ObjectAnnotation.load(path).valid(GRASPNESS_MAX_MU)
            points = len(valid)
            graspable = valid.reshape(points, -1).any(axis=1).mean()
            return f"{points} | {int(valid.sum())} | {100 * graspable:.0f} %"
    return "- | - | -"


def _yes(flag: bool) -> str:
    return "yes" if flag else "no"


if __name__ == "__main__":
    sys.exit(main())
