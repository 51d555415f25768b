"""The network's inner loops as compiled C++, built on first use: the sparse conv's kernel-map
sums (forward, input and weight gradients) and kernel-map queries against a dense table
(models/kernel_map_conv.cpp), and the grouping's cylinder query (models/cylinder_query.cpp).

Why by hand: torch ops can only gather the pairs' rows into a buffer, multiply it offset by
offset and scatter the products back, which leaves the conv at about a third of a plain
matmul's FLOP/s on the CPU (docs/results/journal "Sixth pass"); the fused loops read each row
straight into registers. The queries, as torch ops, materialise (offsets, sites) index, hit
and nonzero tensors; the loop writes the pairs. No maintained CPU library does either for
these kernel maps. The cylinder query as torch ops builds every seed's frame of every point
and a top-k per radius; the loop stops at each cylinder's first members.

The library is compiled with the machine's C++ compiler (``$CXX``, else ``c++``) for the CPU
it runs on (-march=native) and cached in ``$GRASPD_KERNEL_CACHE`` (default
``$XDG_CACHE_HOME/graspd/kernels``, else ``~/.cache/graspd/kernels``), keyed by the source,
the flags, the compiler and the CPU, so a shared home directory never hands one CPU's build
to another. The cache folder and the library must be this user's and writable by no one
else, or the library is not loaded. Each build records the library's size and SHA-256 beside
it; a cached library unlike its record (truncated, overwritten, or built before records were
kept) is built again, never loaded: mapping half a library kills the process with SIGBUS.
Where there is no compiler, the build fails or the library lacks a function, ``available()``
is False, one warning names the path and the reason, and the torch path runs (same sums up
to float order). ``GRASPD_NATIVE_CONV=0`` turns the library off. It is linked with -fopenmp;
torch has loaded its OpenMP runtime (same soname) before, so the kernel's threads are
torch's own pool, sized by ``torch.get_num_threads()``.
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import json
import logging
import os
import platform
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import Tensor

from graspd.core.files import cache_dir, write_bytes_atomic

LOG = logging.getLogger(__name__)
SOURCES = tuple(Path(__file__).with_name(name) for name in ("kernel_map_conv.cpp", "cylinder_query.cpp"))
DISABLE_ENV = "GRASPD_NATIVE_CONV"  # "0": always the torch path
CACHE_ENV = "GRASPD_KERNEL_CACHE"
NATIVE = "native"  # -march: the CPU the library runs on (tests also build a baseline target)
LANES = 8  # output columns a vector holds (kernel_map_conv.cpp kLanes)
# Where W[k] is large and every offset has many pairs, MKL's per-offset matmuls on the gathered
# rows match or beat the fused loop (the paper-size erf's 192-320 x 192 layers at 1.3k-12.7k
# sites took 1.0-1.2x the torch ops' time, docs/results/journal "Eighth pass"): those keep torch ops.
WIDE_WEIGHT = 32768  # Cin x Cout
WIDE_PAIRS = 256  # pairs per kernel offset
MAX_RADII = 8  # cylinder radii of one query (cylinder_query.cpp kMaxRadii)
_BUILD_TIMEOUT_S = 120


def _cpu_identity() -> str:
    """The CPU's model and feature flags (Linux), else what platform knows."""
    try:
        lines = Path("/proc/cpuinfo").read_text().splitlines()
    except OSError:
        return platform.processor()
    wanted = ("model name", "flags", "Features", "CPU part")
    return "\n".join(sorted({line for line in lines if line.split(":")[0].strip() in wanted}))


def _check_private(path: Path) -> None:
    """Loading a library runs its code: only files and folders of this user that no one else
    may write (a shared, world-writable cache folder would let anyone plant one)."""
    info = path.stat()
    if hasattr(os, "getuid") and info.st_uid != os.getuid():
        raise RuntimeError(f"{path} belongs to another user")
    if info.st_mode & 0o022:
        raise RuntimeError(f"{path} is writable by other users (mode {info.st_mode & 0o777:o})")


def _flags(march: str) -> tuple[str, ...]:
    return ("-O3", f"-march={march}", "-ffp-contract=fast", "-fopenmp", "-shared", "-fPIC", "-std=c++17")


def _fingerprint(data: bytes) -> dict[str, int | str]:
    return {"size": len(data), "sha256": hashlib.sha256(data).hexdigest()}


def _record_of(library: Path) -> Path:
    """Where the size and SHA-256 of a library, as its build wrote it, are kept."""
    return library.with_suffix(".json")


def _mismatch(library: Path) -> str | None:
    """Why the cached library is not the file its build wrote, or None where it is."""
    record = _record_of(library)
    try:
        recorded = json.loads(record.read_text())
        size, digest = int(recorded["size"]), str(recorded["sha256"])
    except FileNotFoundError:
        return f"no size and SHA-256 recorded at its build ({record})"
    except (OSError, ValueError, TypeError, KeyError) as error:
        return f"its build record {record} is unreadable ({error!r})"
    found = _fingerprint(library.read_bytes())
    if found["size"] != size:
        return f"{found['size']} bytes where its build wrote {size}"
    if found["sha256"] != digest:
        return "its SHA-256 differs from the one recorded at its build"
    return None


def _build_error(compiler: str, run: subprocess.CompletedProcess) -> str:
    """One line: the compiler's first error, else its last line of output."""
    lines = run.stderr.strip().splitlines() or ["no output"]
    reason = next((line for line in lines if "error" in line), lines[-1])
    return f"{compiler} exited {run.returncode}: {reason}"


def _build(compiler: str, march: str) -> Path:
    flags = _flags(march)
    version = subprocess.run([compiler, "--version"], capture_output=True, text=True, check=True,
                             timeout=_BUILD_TIMEOUT_S).stdout
    key = hashlib.sha256("\0".join([*(source.read_text() for source in SOURCES), " ".join(flags), version,
                                    platform.machine(), _cpu_identity()]).encode()).hexdigest()[:16]
    target = cache_dir(CACHE_ENV, "kernels") / f"kernel_map_conv-{key}.so"
    target.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
    _check_private(target.parent)
    if target.exists():
        _check_private(target)
        if (mismatch := _mismatch(target)) is None:
            return target
        LOG.warning("%s is not loaded, %s: building it again", target, mismatch)
    # Build beside the target and rename: processes that start together never load half a file.
    with tempfile.TemporaryDirectory(dir=target.parent) as tmp:
        built = Path(tmp) / target.name
        run = subprocess.run([compiler, *flags, *map(str, SOURCES), "-o", str(built)], capture_output=True,
                             text=True, timeout=_BUILD_TIMEOUT_S)
        if run.returncode:
            raise RuntimeError(_build_error(compiler, run))
        fingerprint = _fingerprint(built.read_bytes())
        os.replace(built, target)
    write_bytes_atomic(_record_of(target), json.dumps(fingerprint).encode())
    LOG.info("built the sparse conv's native kernel: %s", target)
    return target


@dataclass(frozen=True)
class _Library:
    kernel_map_conv: ctypes._CFuncPtr
    kernel_map_weight_grad: ctypes._CFuncPtr
    match_pairs: ctypes._CFuncPtr
    occupancy: ctypes._CFuncPtr
    table_cells: ctypes._CFuncPtr
    cylinder_query: ctypes._CFuncPtr


def _bind(cdll: ctypes.CDLL) -> _Library:
    """The library's functions with their signatures; AttributeError where one is missing."""
    p, i, f, threads = ctypes.c_void_p, ctypes.c_int64, ctypes.c_float, ctypes.c_int
    signatures = {"graspd_kernel_map_conv": [p, i, p, i, p, p, p, p, i, p, i, threads],
                  "graspd_kernel_map_weight_grad": [p, i, p, i, p, p, p, p, i, p, threads],
                  "graspd_match_pairs": [p, p, i, p, i, p, p, p, threads],
                  "graspd_occupancy": [p, p, i, p, i, p, threads],
                  "graspd_table_cells": [p, i, p, p, i, i, p, p, p, threads],
                  "graspd_cylinder_query": [p, i, i, p, p, i, p, p, i, f, f, i, p, p, p, threads]}
    for name, argtypes in signatures.items():
        getattr(cdll, name).argtypes = argtypes
        getattr(cdll, name).restype = ctypes.c_int if name == "graspd_table_cells" else None
    return _Library(cdll.graspd_kernel_map_conv, cdll.graspd_kernel_map_weight_grad, cdll.graspd_match_pairs,
                    cdll.graspd_occupancy, cdll.graspd_table_cells, cdll.graspd_cylinder_query)


@functools.cache
def _library(march: str = NATIVE) -> _Library | None:
    """The library built for ``march`` (a -march value) and loaded, or None (and one warning)
    where it cannot be had."""
    if os.environ.get(DISABLE_ENV, "1") == "0":
        return None
    compiler = os.environ.get("CXX") or shutil.which("c++") or shutil.which("g++")
    if compiler is None:
        LOG.warning("no C++ compiler (set CXX or install g++): the sparse conv runs on torch ops, "
                    "a detection 1.25-1.45x slower on the CPU")
        return None
    try:
        return _bind(ctypes.CDLL(str(_build(compiler, march))))
    except (OSError, RuntimeError, AttributeError, subprocess.SubprocessError) as error:
        LOG.warning("the sparse conv's native kernel is not used, torch ops run instead: %s", error)
        return None


def available() -> bool:
    """Whether the compiled library is loaded (building it on the first call)."""
    return _library() is not None


def applies(feats: Tensor, weight: Tensor, pairs_per_offset: float) -> bool:
    """Whether these operands take the native kernel-map sums: CPU float32, output columns a
    multiple of LANES, not a wide layer with many pairs (below), and the library loaded.
    Everything else (CUDA, float64) takes torch ops."""
    if weight.shape[1] * weight.shape[2] > WIDE_WEIGHT and pairs_per_offset > WIDE_PAIRS:
        return False
    return (feats.device.type == "cpu" and feats.dtype == torch.float32 and weight.dtype == torch.float32
            and weight.shape[2] % LANES == 0 and available())


def builds_maps(coords: Tensor) -> bool:
    """Whether kernel-map queries on these coordinates take the native loops (CPU)."""
    return coords.device.type == "cpu" and available()


def kernel_map_conv_(out: Tensor, feats: Tensor, weight: Tensor, in_idx: Tensor, out_idx: Tensor,
                     offsets: Tensor, starts: Tensor) -> Tensor:
    """out[out_idx[p]] += feats[in_idx[p]] @ weight[offsets[s]] for p in [starts[s], starts[s + 1]).

    out (M, Cout), feats (N, Cin), weight (K, Cin, Cout): CPU float32 (``applies``); the
    index tensors int64. Indices are trusted (they come from a kernel map). In place; no grad.
    """
    feats, weight = feats.contiguous(), weight.contiguous()
    if not out.is_contiguous():
        raise ValueError("out must be contiguous")
    _library().kernel_map_conv(feats.data_ptr(), feats.shape[1], weight.data_ptr(), weight.shape[2],
                               in_idx.data_ptr(), out_idx.data_ptr(), offsets.data_ptr(), starts.data_ptr(),
                               len(offsets), out.data_ptr(), len(out), torch.get_num_threads())
    return out


def kernel_map_weight_grad_(grad_weight: Tensor, feats: Tensor, grad_out: Tensor, in_idx: Tensor,
                            out_idx: Tensor, offsets: Tensor, starts: Tensor) -> Tensor:
    """grad_weight[offsets[s]] += feats[in_idx[p]]^T grad_out[out_idx[p]] summed over the pairs p
    of each run s (as ``kernel_map_conv_``). grad_weight (K, Cin, Cout), feats (N, Cin),
    grad_out (M, Cout): CPU float32, Cout a multiple of LANES. In place."""
    feats, grad_out = feats.contiguous(), grad_out.contiguous()
    if not grad_weight.is_contiguous():
        raise ValueError("grad_weight must be contiguous")
    _library().kernel_map_weight_grad(feats.data_ptr(), feats.shape[1], grad_out.data_ptr(),
                                      grad_out.shape[1], in_idx.data_ptr(), out_idx.data_ptr(),
                                      offsets.data_ptr(), starts.data_ptr(), len(offsets),
                                      grad_weight.data_ptr(), torch.get_num_threads())
    return grad_weight


def match_pairs(table: Tensor, base_cells: Tensor, deltas: Tensor) -> tuple[Tensor, Tensor, list[int]]:
    """The pairs of a dense-table lookup (models/sparse_conv.py ``_DenseTable``): rows (P,) into
    the base sites, other (P,) into the table's sites, grouped by offset, rows ascending
    inside a group, and the K counts, as ``MapCache._match`` returns them."""
    table, base_cells, deltas = table.contiguous(), base_cells.contiguous(), deltas.contiguous()
    rows = torch.empty(len(deltas) * len(base_cells), dtype=torch.int64)
    other = torch.empty_like(rows)
    counts = torch.empty(len(deltas), dtype=torch.int64)
    _library().match_pairs(table.data_ptr(), base_cells.data_ptr(), len(base_cells), deltas.data_ptr(),
                           len(deltas), rows.data_ptr(), other.data_ptr(), counts.data_ptr(),
                           torch.get_num_threads())
    pairs = int(counts.sum())
    # Copies of the front, so that the map cache does not keep the (K * M) buffers alive.
    return rows[:pairs].clone(), other[:pairs].clone(), counts.tolist()


def occupancy(table: Tensor, base_cells: Tensor, deltas: Tensor) -> Tensor:
    """(M, K) float32: 1 where base site m's cell plus offset k holds a site, else 0."""
    table, base_cells, deltas = table.contiguous(), base_cells.contiguous(), deltas.contiguous()
    occupied = torch.empty((len(base_cells), len(deltas)), dtype=torch.float32)
    _library().occupancy(table.data_ptr(), base_cells.data_ptr(), len(base_cells), deltas.data_ptr(),
                         len(deltas), occupied.data_ptr(), torch.get_num_threads())
    return occupied


def table_cells(coords: Tensor, lo: list[int], extent: list[int], num_batches: int, step: int,
                reach_lo: list[int], reach_hi: list[int]) -> Tensor | None:
    """(N,) int64 cell of each site of coords (N, 4) in a dense table (models/sparse_conv.py
    ``_SiteTable``), or None where a site or its reach (steps along x, y, z) leaves the box."""
    coords = coords.contiguous()
    cells = torch.empty(len(coords), dtype=torch.int64)
    vector = ctypes.c_int64 * 3
    inside = _library().table_cells(coords.data_ptr(), len(coords), vector(*lo), vector(*extent), num_batches,
                                    step, vector(*reach_lo), vector(*reach_hi), cells.data_ptr(),
                                    torch.get_num_threads())
    return cells if inside else None


def queries_cylinders(xyz: Tensor, centers: Tensor, rot: Tensor, radii: tuple[float, ...]) -> bool:
    """Whether this cylinder query takes the native loop: CPU float32, some points, at most
    MAX_RADII radii."""
    tensors = (xyz, centers, rot)
    return (all(t.device.type == "cpu" and t.dtype == torch.float32 for t in tensors)
            and xyz.shape[1] > 0 and len(radii) <= MAX_RADII and available())


def cylinder_query(xyz: Tensor, centers: Tensor, rot: Tensor, radii: tuple[float, ...], hmin: float,
                   hmax: float, nsample: int, center_index: Tensor) -> tuple[Tensor, Tensor]:
    """Each radius's cylinder members (R, B, M, nsample) int64 and their grasp-frame xyz over
    the radius (R, B, M, nsample, 3), as models/grouping.py ``cylinder_members`` and
    ``grouped_xyz`` give them (``queries_cylinders`` operands; radii ascending)."""
    B, N, _ = xyz.shape
    M = centers.shape[1]
    xyz, centers, rot = xyz.contiguous(), centers.contiguous(), rot.contiguous()
    center_index = center_index.to(torch.int64).contiguous()
    idx = torch.empty((len(radii), B, M, nsample), dtype=torch.int64)
    grouped = torch.empty((len(radii), B, M, nsample, 3), dtype=torch.float32)
    vector = ctypes.c_float * len(radii)
    _library().cylinder_query(xyz.data_ptr(), B, N, centers.data_ptr(), rot.data_ptr(), M, vector(*radii),
                              vector(*(r**2 for r in radii)), len(radii), hmin, hmax, nsample,
                              center_index.data_ptr(), idx.data_ptr(), grouped.data_ptr(),
                              torch.get_num_threads())
    return idx, grouped
