"""graspd's on-disk scene dataset, format version 1.

    DIR/dataset.json                      DatasetInfo: split, seed, camera, objects, settings
    DIR/objects/<object>.npz              object annotation (labels.annotation)
    DIR/objects/meshes/...                generated primitive meshes (sim_client.objects)
    DIR/scenes/scene_XXXX/scene.json      SceneRecord: objects with instance ids and poses
    DIR/scenes/scene_XXXX/collision.npz   per object "inst_<id>": packed bits of a
                                          (P, 300, 12, 4) bool, the object's label grasps
                                          colliding with the other objects or the table
    DIR/scenes/scene_XXXX/frames/XXXX.npz FrameRecord: one camera view and its point labels
    DIR/scenes/scene_XXXX/COMPLETE        written last; scenes without it are redone

Meshes are referenced portably: "pybullet_data://random_urdfs/123/123.obj",
"ycb://011_banana/google_16k/textured.obj" (resolved with --ycb / $GRASPD_YCB_DIR) or a
path relative to DIR. Poses are 4x4 float64, named T_<to>_<from>; the world frame has the
table top at z = 0.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from graspd.core.camera import CameraIntrinsics
from graspd.core.files import save_npz, write_text_atomic

FORMAT_NAME = "graspd-scenes"
FORMAT_VERSION = 1
SPLITS = ("train", "seen", "similar", "novel")


def resolve_mesh_uri(uri: str, root: Path, ycb_dir: Path | None = None) -> Path:
    """Turn a dataset mesh reference into a file path (see the module doc)."""
    if uri.startswith("pybullet_data://"):
        import pybullet_data  # only the datasets that use it need pybullet

        return Path(pybullet_data.getDataPath()) / uri.removeprefix("pybullet_data://")
    if uri.startswith("ycb://"):
        ycb_dir = ycb_dir or default_ycb_dir()
        if ycb_dir is None:
            raise FileNotFoundError(f"{uri} needs the YCB meshes: pass --ycb DIR or set GRASPD_YCB_DIR")
        return Path(ycb_dir) / uri.removeprefix("ycb://")
    return root / uri


def mesh_uri(path: Path, root: Path, ycb_dir: Path | None) -> str:
    """The dataset reference of a mesh file, resolve_mesh_uri's inverse (see the module doc)."""
    import pybullet_data  # only the datasets that use it need pybullet

    path = Path(path).resolve()
    for prefix, base in (("pybullet_data://", Path(pybullet_data.getDataPath()).resolve()),
                         ("ycb://", ycb_dir.resolve() if ycb_dir else None)):
        if base is not None and path.is_relative_to(base):
            return prefix + str(path.relative_to(base))
    return str(path.relative_to(root.resolve())) if path.is_relative_to(root.resolve()) else str(path)


def default_ycb_dir() -> Path | None:
    env = os.environ.get("GRASPD_YCB_DIR")
    return Path(env) if env else None


@dataclass(frozen=True)
class ObjectEntry:
    """One object of the dataset: its mesh (URI), the mesh scale to metres, its source set."""

    mesh: str
    scale: float
    source: str
    annotation: str  # path relative to the dataset root


@dataclass(frozen=True)
class DatasetInfo:
    split: str
    seed: int
    views_per_scene: int
    intrinsics: CameraIntrinsics
    depth_noise: dict
    annotation_config: str  # AnnotationConfig JSON
    objects: dict[str, ObjectEntry]
    num_scenes: int
    format_version: int = FORMAT_VERSION

    def save(self, root: Path) -> None:
        data = asdict(self)
        data["intrinsics"] = self.intrinsics.to_dict()
        data["format"] = FORMAT_NAME
        _write_json(root / "dataset.json", data)

    @classmethod
    def load(cls, root: Path) -> DatasetInfo:
        path = root / "dataset.json"
        if not path.is_file():
            raise FileNotFoundError(f"not a graspd dataset (no dataset.json): {root}")
        data = json.loads(path.read_text())
        if data.get("format") != FORMAT_NAME or data.get("format_version") != FORMAT_VERSION:
            raise ValueError(f"{path}: format {data.get('format')} v{data.get('format_version')}, "
                             f"this graspd reads {FORMAT_NAME} v{FORMAT_VERSION}")
        data.pop("format")
        data["intrinsics"] = CameraIntrinsics.from_dict(data["intrinsics"])
        data["objects"] = {k: ObjectEntry(**v) for k, v in data["objects"].items()}
        return cls(**data)


@dataclass(frozen=True)
class SceneObjectRecord:
    instance_id: int
    name: str
    T_world_obj: np.ndarray


@dataclass(frozen=True)
class SceneRecord:
    index: int
    seed: int
    mode: str
    objects: tuple[SceneObjectRecord, ...]

    def save(self, scene_dir: Path) -> None:
        _write_json(scene_dir / "scene.json", {
            "index": self.index, "seed": self.seed, "mode": self.mode,
            "objects": [{"instance_id": o.instance_id, "name": o.name,
                         "T_world_obj": np.asarray(o.T_world_obj).tolist()} for o in self.objects]})

    @classmethod
    def load(cls, scene_dir: Path) -> SceneRecord:
        data = json.loads((scene_dir / "scene.json").read_text())
        objects = tuple(SceneObjectRecord(o["instance_id"], o["name"], np.asarray(o["T_world_obj"]))
                        for o in data["objects"])
        return cls(data["index"], data["seed"], data["mode"], objects)


@dataclass(frozen=True)
class FrameRecord:
    """One rendered view with its labels.

    depth: (H, W) uint16 millimetres (0 = no return); rgb: (H, W, 3) uint8;
    instance: (H, W) uint16, 0 = table/background, else the scene's instance id;
    T_world_cam: (4, 4) OpenCV camera pose; K: (3, 3);
    graspness: (H, W) float16, point graspness of the nearest label point, min-max
    normalised over the frame's object pixels (0 off objects);
    label_point: (H, W) int32, index of that nearest label point within its object's
    annotation (-1 off objects).
    """

    depth: np.ndarray
    rgb: np.ndarray
    instance: np.ndarray
    T_world_cam: np.ndarray
    K: np.ndarray
    graspness: np.ndarray
    label_point: np.ndarray

    DEPTH_SCALE = 1000.0  # depth units per metre

    @property
    def intrinsics(self) -> CameraIntrinsics:
        return CameraIntrinsics.from_matrix(self.K, self.depth.shape)

    @property
    def depth_m(self) -> np.ndarray:
        return self.depth.astype(np.float32) / np.float32(self.DEPTH_SCALE)

    def save(self, path: Path) -> None:
        save_npz(path, depth=self.depth, rgb=self.rgb, instance=self.instance, T_world_cam=self.T_world_cam,
                 K=self.K, graspness=self.graspness, label_point=self.label_point)

    @classmethod
    def load(cls, path: Path) -> FrameRecord:
        with np.load(path, allow_pickle=False) as f:
            return cls(**{k: f[k] for k in ("depth", "rgb", "instance", "T_world_cam", "K",
                                            "graspness", "label_point")})


def scene_dir(root: Path, index: int) -> Path:
    return root / "scenes" / f"scene_{index:04d}"


def frame_path(root: Path, scene: int, frame: int) -> Path:
    return scene_dir(root, scene) / "frames" / f"{frame:04d}.npz"


def save_collision(path: Path, masks: dict[int, np.ndarray]) -> None:
    """masks: instance id -> (P, V, A, D) bool, stored bit-packed."""
    arrays = {}
    for inst, mask in masks.items():
        arrays[f"inst_{inst}"] = np.packbits(mask, axis=None)
        arrays[f"shape_{inst}"] = np.asarray(mask.shape, dtype=np.int64)
    save_npz(path, **arrays)


@dataclass(frozen=True)
class PackedRows:
    """A (P, ...) bool mask kept bit-packed per row; indexing unpacks only the rows asked for
    (a training sample reads a third of an object's label points,
    docs/results/journal/2026-12-17-speed-third-pass.md)."""

    bits: np.ndarray  # (P, ceil(row_size / 8)) uint8
    shape: tuple[int, ...]

    @property
    def nbytes(self) -> int:
        return self.bits.nbytes

    def __getitem__(self, rows: np.ndarray | slice) -> np.ndarray:
        """rows: label-point indices or a slice -> (len(rows), *shape[1:]) bool."""
        bits = self.bits[rows]
        row_size = int(np.prod(self.shape[1:]))
        return np.unpackbits(bits, axis=1, count=row_size).view(bool).reshape(len(bits), *self.shape[1:])


@dataclass(frozen=True)
class FreeCells:
    """The False cells of a (P, ...) bool mask that is mostly True, as a list of flat indices:
    the rest of a scene blocks 97.5-100 % of an object's grasps
    (docs/results/journal/2026-12-18-speed-fifth-pass.md), so the list is smaller than the
    packed mask (7-52 % of it on data/seen) and masks a sample's label rows without unpacking them."""

    flat: np.ndarray  # (F,) ascending flat indices into the (P, ...) mask
    shape: tuple[int, ...]

    @classmethod
    def from_packed(cls, packed: PackedRows) -> FreeCells:
        row_size = int(np.prod(packed.shape[1:]))
        free_bytes = ~packed.bits
        row, byte = np.nonzero(free_bytes)
        bits = np.unpackbits(free_bytes[row, byte][:, None], axis=1).view(bool)  # (nz, 8), MSB first
        hit, bit = np.nonzero(bits)
        cols = byte[hit] * 8 + bit
        inside = cols < row_size  # packbits pads the last byte of a row with zeros
        dtype = np.int32 if packed.shape[0] * row_size < 2**31 else np.int64
        return cls((row[hit][inside] * row_size + cols[inside]).astype(dtype), packed.shape)

    @property
    def nbytes(self) -> int:
        return self.flat.nbytes

    def keep_free(self, values: np.ndarray, rows: np.ndarray | slice = slice(None)) -> np.ndarray:
        """values: (len(rows), *shape[1:]), the mask's rows ``rows`` (unique indices or a
        slice; possibly none) of some array -> a copy with 0 in every blocked cell."""
        picked = np.arange(self.shape[0])[rows]
        if len(np.unique(picked)) != len(picked):
            raise ValueError("keep_free needs unique rows")
        position = np.full(self.shape[0], -1, dtype=np.int64)
        position[picked] = np.arange(len(picked))
        row_size = int(np.prod(self.shape[1:]))
        row, col = np.divmod(self.flat, row_size)
        at = position[row]
        free = at >= 0
        flat_values = values.reshape(len(picked), row_size)
        out = np.zeros_like(flat_values)
        out[at[free], col[free]] = flat_values[at[free], col[free]]
        return out.reshape(values.shape)


def load_collisions(path: Path) -> dict[int, PackedRows]:
    """The masks ``save_collision`` wrote, by instance id, still packed."""
    masks = {}
    with np.load(path, allow_pickle=False) as f:
        for name in f.files:
            if not name.startswith("inst_"):
                continue
            inst = int(name.removeprefix("inst_"))
            shape = tuple(int(s) for s in f[f"shape_{inst}"])
            flat, row_size = f[name], int(np.prod(shape[1:]))
            if row_size % 8:  # stored packed as one run of bits: rows do not start on bytes
                rows = np.unpackbits(flat, count=int(np.prod(shape))).reshape(shape[0], -1)
                flat = np.packbits(rows, axis=1)
            masks[inst] = PackedRows(flat.reshape(shape[0], -1), shape)
    return masks


# -- sharded generation ------------------------------------------------------------------
def dataset_problems(root: Path) -> list[str]:
    """What keeps ``root`` from being a whole dataset: scenes without COMPLETE, frames or
    object labels missing. Empty when complete."""
    info = DatasetInfo.load(root)
    problems = []
    missing = [i for i in range(info.num_scenes) if not (scene_dir(root, i) / "COMPLETE").is_file()]
    if missing:
        shown = ", ".join(str(i) for i in missing[:10]) + (", ..." if len(missing) > 10 else "")
        problems.append(f"{len(missing)} of {info.num_scenes} scenes are not complete: {shown}")
    for i in sorted(set(range(info.num_scenes)) - set(missing)):
        frames = [f for f in range(info.views_per_scene) if not frame_path(root, i, f).is_file()]
        if frames:
            problems.append(f"scene {i}: frames {frames} missing")
        for obj in SceneRecord.load(scene_dir(root, i)).objects:
            entry = info.objects.get(obj.name)
            if entry is None:
                problems.append(f"scene {i}: object {obj.name} is not in dataset.json")
            elif not (root / entry.annotation).is_file():
                problems.append(f"scene {i}: labels of {obj.name} missing ({entry.annotation})")
    return problems


def merge_shards(shards: list[Path], out: Path) -> DatasetInfo:
    """Join the folders of one ``grasp-datagen --shard`` generation into ``out``: the shards'
    settings must agree, every file two shards both hold must be the same, and the result
    must be complete (``dataset_problems``). Returns the merged DatasetInfo."""
    infos = [DatasetInfo.load(shard) for shard in shards]
    settings = {k: v for k, v in asdict(infos[0]).items() if k != "objects"}
    objects: dict[str, ObjectEntry] = {}
    for shard, info in zip(shards, infos, strict=True):
        other = {k: v for k, v in asdict(info).items() if k != "objects"}
        if other != settings:
            field = next(k for k in settings if settings[k] != other[k])
            raise ValueError(f"{shard}: {field} {other[field]!r} differs from {shards[0]}'s "
                             f"{settings[field]!r}")
        for name, entry in info.objects.items():
            if objects.setdefault(name, entry) != entry:
                raise ValueError(f"{shard}: object {name} differs from another shard's")
    out.mkdir(parents=True, exist_ok=True)
    for shard in shards:
        _copy_tree(shard / "objects", out / "objects")
        for i in range(infos[0].num_scenes):
            source = scene_dir(shard, i)
            if (source / "COMPLETE").is_file() and not (scene_dir(out, i) / "COMPLETE").is_file():
                _copy_tree(source, scene_dir(out, i), last="COMPLETE")
    merged = dataclasses.replace(infos[0], objects=objects)
    merged.save(out)
    problems = dataset_problems(out)
    if problems:
        raise ValueError("; ".join(problems))
    return merged


def _copy_tree(source: Path, target: Path, last: str | None = None) -> None:
    """Copy the finished files under source (not .partial ones); a file already in target
    must hold the same bytes. ``last`` is copied after all others (a completion marker)."""
    if not source.is_dir():
        return
    files = sorted(p for p in source.rglob("*") if p.is_file() and ".partial" not in p.name)
    files.sort(key=lambda p: p.name == last)
    for path in files:
        dest = target / path.relative_to(source)
        if dest.is_file():
            if dest.read_bytes() != path.read_bytes():
                raise ValueError(f"{path} differs from {dest}, which another shard wrote")
            continue
        dest.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(path, dest)


def _write_json(path: Path, data: dict) -> None:
    write_text_atomic(path, json.dumps(data, indent=1, sort_keys=True))
