"""Which objects of a large catalogue a photo may show, before it is matched to each one's
repository: one inner-product index over every object's unit descriptors (FAISS where
installed, `pip install 'rgb2cad[faiss]'`, else an exact numpy search), cached beside the
repository (REPO.h5.index/, docs/formats.md). Below CatalogueConfig.index_from objects
every object is matched exactly, as without it.

The descriptors are projected on their top `dims` principal directions first (uncentred, so
inner products are kept): on the LM-O repository the top 128 of 2048 hold 96 % of their
energy, and the index is 16 times smaller.
"""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rgb2cad.cache.atomic import atomic_path, write_text_atomic
from rgb2cad.cache.repository import iter_descriptors, list_objects, read_attrs
from rgb2cad.pipeline.estimate.config import CatalogueConfig

log = logging.getLogger(__name__)
INDEX_FORMAT = "rgb2cad-catalogue-index/1"
TRAIN_SAMPLE = 30_000  # descriptors that fit the projection and the inverted lists


def _faiss():
    try:
        import faiss
    except ImportError:
        return None
    return faiss


@dataclass
class CatalogueIndex:
    object_ids: list[str]
    projection: np.ndarray  # (D, d) float32
    owners: np.ndarray  # (N,) int32: the object (index into object_ids) of each descriptor
    index: object  # a faiss IndexIVFFlat over the projected descriptors, or their (N, d) array

    @classmethod
    def build(cls, descriptors: Callable[[], Iterable[tuple[str, np.ndarray]]],
              config: CatalogueConfig = CatalogueConfig()) -> CatalogueIndex:
        """From `descriptors()`, an iterable of (object id, (M, D) unit descriptors) that is
        read twice (a sample, then everything), one object at a time: a catalogue larger
        than the memory is never held whole."""
        ids, counts, sample = [], [], []
        for oid, desc in descriptors():
            ids.append(oid)
            counts.append(len(desc))
            sample.append(np.asarray(desc[:: max(1, len(desc) // 200)], np.float32))
        sample = np.concatenate(sample)
        if len(sample) > TRAIN_SAMPLE:
            sample = sample[np.random.default_rng(0).choice(len(sample), TRAIN_SAMPLE, False)]
        # The top eigenvectors of the (D, D) Gram matrix: the sample's principal directions
        # about the origin, a tenth of the time of its SVD.
        _, vectors = np.linalg.eigh(sample.T.astype(np.float64) @ sample)
        projection = np.ascontiguousarray(vectors[:, ::-1][:, : config.dims], dtype=np.float32)
        owners = np.repeat(np.arange(len(ids), dtype=np.int32), counts)
        faiss = _faiss()
        if faiss is None:
            index = np.concatenate([np.asarray(d, np.float32) @ projection
                                    for _, d in descriptors()])
            return cls(ids, projection, owners, index)
        dims = projection.shape[1]
        # About sqrt(N) lists, each trained on 39 or more descriptors (FAISS's minimum).
        lists = int(max(1, min(np.sqrt(len(owners)), 4096, len(sample) // 39)))
        index = faiss.IndexIVFFlat(faiss.IndexFlatIP(dims), dims, lists,
                                   faiss.METRIC_INNER_PRODUCT)
        index.train(sample @ projection)
        for _, desc in descriptors():
            index.add(np.asarray(desc, np.float32) @ projection)
        index.nprobe = min(config.nprobe, lists)
        return cls(ids, projection, owners, index)

    def shortlist(self, query: np.ndarray, config: CatalogueConfig = CatalogueConfig()
                  ) -> list[str]:
        """The config.shortlist objects most like the photo's descriptors (Q, D): each
        object scores the sum over the photo's keypoints of its best similarity among their
        config.neighbours nearest catalogue descriptors (as matching scores objects)."""
        if len(query) == 0:
            return self.object_ids[: config.shortlist]
        q = np.ascontiguousarray(np.asarray(query, np.float32) @ self.projection)
        k = min(config.neighbours, len(self.owners))
        if isinstance(self.index, np.ndarray):
            sim = q @ self.index.T
            found = np.argpartition(-sim, k - 1, axis=1)[:, :k]
            sims = np.take_along_axis(sim, found, axis=1)
        else:
            sims, found = self.index.search(q, k)
        valid = found >= 0
        rows = np.repeat(np.arange(len(q)), k).reshape(len(q), k)[valid]
        best = np.zeros((len(q), len(self.object_ids)), np.float32)
        np.maximum.at(best, (rows, self.owners[found[valid]]), np.maximum(sims[valid], 0))
        order = np.argsort(-best.sum(axis=0), kind="stable")[: config.shortlist]
        return [self.object_ids[i] for i in order]

    @property
    def backend(self) -> str:
        return "numpy" if isinstance(self.index, np.ndarray) else "faiss"


def index_dir(repo_path: Path) -> Path:
    repo_path = Path(repo_path)
    return repo_path.with_name(repo_path.name + ".index")


def _stamp(repo_path: Path, config: CatalogueConfig, backend: str) -> dict:
    """What the cached index was built from: the repository file as it is now."""
    stat = Path(repo_path).stat()
    return {"format": INDEX_FORMAT, "repository_bytes": stat.st_size,
            "repository_mtime_ns": stat.st_mtime_ns, "dims": config.dims, "backend": backend,
            "model_sha256": read_attrs(repo_path).get("model_sha256")}


def save_index(index: CatalogueIndex, repo_path: Path, config: CatalogueConfig) -> None:
    """Into REPO.h5.index/, each file renamed into place, meta.json (the stamp) last."""
    folder = index_dir(repo_path)
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "meta.json").unlink(missing_ok=True)
    for name, array in (("projection.npy", index.projection), ("owners.npy", index.owners)):
        with atomic_path(folder / name) as tmp, open(tmp, "wb") as f:
            np.save(f, array)
    if index.backend == "faiss":
        with atomic_path(folder / "ivf.faiss") as tmp:
            _faiss().write_index(index.index, str(tmp))
    else:
        with atomic_path(folder / "vectors.npy") as tmp, open(tmp, "wb") as f:
            np.save(f, index.index)
    write_text_atomic(folder / "object_ids.json", json.dumps(index.object_ids))
    write_text_atomic(folder / "meta.json", json.dumps(_stamp(repo_path, config,
                                                              index.backend)) + "\n")


def load_index(repo_path: Path, config: CatalogueConfig) -> CatalogueIndex | None:
    """The cached index where it was built from the repository as it is now, else None."""
    folder = index_dir(repo_path)
    try:
        meta = json.loads((folder / "meta.json").read_text())
        if meta != _stamp(repo_path, config, meta.get("backend")) or \
                (meta["backend"] == "faiss" and _faiss() is None):
            return None
        if meta["backend"] == "faiss":
            vectors = _faiss().read_index(str(folder / "ivf.faiss"))
            vectors.nprobe = min(config.nprobe, vectors.nlist)
        else:
            vectors = np.load(folder / "vectors.npy")
        return CatalogueIndex(json.loads((folder / "object_ids.json").read_text()),
                              np.load(folder / "projection.npy"),
                              np.load(folder / "owners.npy"), vectors)
    except (OSError, ValueError, KeyError, RuntimeError):  # absent, stale or damaged: rebuild
        return None


def catalogue_index(repo_path: Path, config: CatalogueConfig = CatalogueConfig()
                    ) -> CatalogueIndex | None:
    """The index of the repository's objects where they are config.index_from or more
    (None below: exact matching), from the cache beside it, else built and cached."""
    ids = list_objects(repo_path)
    if config.index_from <= 0 or len(ids) < config.index_from:
        return None
    index = load_index(repo_path, config)
    if index is not None:
        return index

    log.info("%s: indexing the descriptors of %d objects", repo_path, len(ids))
    index = CatalogueIndex.build(lambda: iter_descriptors(repo_path, ids), config)
    if os.access(Path(repo_path).parent, os.W_OK):
        save_index(index, repo_path, config)
    return index
