"""Per-object grasp labels decoded once into uncompressed arrays and memory-mapped.

A training sample reads about a third of the label rows of each of its 5-10 objects, but an
object's compressed annotation costs ~80 ms to decode whole. An in-memory cache of decoded
objects thrashes as soon as the pool outgrows it (240 objects in a 64-object cache: 27 %
hits, ~0.5 s of decoding per sample). Memory maps of the decoded arrays read only the rows a
sample touches, share their pages among DataLoader workers and outlive the process.

Entries are keyed by the source file (resolved path, size, modification time) and the
decoder's parameters, so an edited or regenerated source is decoded afresh. The default
directory is ``$GRASPD_LABEL_CACHE``, else ``$XDG_CACHE_HOME/graspd/labels``, else
``~/.cache/graspd/labels``; it holds ~15 MB per object of 500 label points.
"""

from __future__ import annotations

import hashlib
import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

import numpy as np

from graspd.core.files import cache_dir

STORE_VERSION = 1  # bump when the decoded arrays change meaning


class ObjectLabels(NamedTuple):
    points: np.ndarray  # (P, 3) float32, object frame
    mu: np.ndarray  # (P, V, A, D) uint8 friction codes, 0 where invalid or self-colliding
    width: np.ndarray  # (P, V, A, D) uint8 width codes


Decoder = Callable[[Path], ObjectLabels]


def default_cache_dir() -> Path:
    return cache_dir("GRASPD_LABEL_CACHE", "labels")


class ObjectLabelStore:
    """source path -> ObjectLabels, decoding each source once per cache directory.

    decoder: reads a source file into ObjectLabels; decoder_key names its parameters (part of
    the cache key, e.g. a width quantum).
    """

    def __init__(self, decoder: Decoder, decoder_key: str, cache_dir: Path | None = None) -> None:
        self.decoder, self.decoder_key = decoder, decoder_key
        self.cache_dir = Path(cache_dir) if cache_dir is not None else default_cache_dir()
        self._open: dict[Path, ObjectLabels] = {}

    def __call__(self, source: Path) -> ObjectLabels:
        source = Path(source).resolve()
        if source not in self._open:
            entry = self.cache_dir / self._key(source)
            if not (entry / "width.npy").is_file():
                self._write(entry, self.decoder(source))
            self._open[source] = ObjectLabels(*(np.load(entry / f"{field}.npy", mmap_mode="r")
                                                for field in ObjectLabels._fields))
        return self._open[source]

    def __getstate__(self) -> dict:
        # DataLoader workers started by spawn get the store pickled: map afresh, not copies.
        return {**self.__dict__, "_open": {}}

    def _key(self, source: Path) -> str:
        stat = source.stat()
        text = f"{STORE_VERSION}|{self.decoder_key}|{source}|{stat.st_size}|{stat.st_mtime_ns}"
        return f"{source.stem}-{hashlib.sha256(text.encode()).hexdigest()[:20]}"

    def _write(self, entry: Path, labels: ObjectLabels) -> None:
        """Write into a private directory, then rename: readers never see a partial entry,
        and of two processes racing to write the same entry one wins and the other's is
        dropped."""
        entry.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{entry.name}-", dir=entry.parent))
        try:
            for field, array in zip(ObjectLabels._fields, labels, strict=True):
                np.save(tmp / f"{field}.npy", np.ascontiguousarray(array))
            try:
                tmp.rename(entry)
            except OSError:
                if not (entry / "width.npy").is_file():
                    raise
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
