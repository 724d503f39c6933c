"""Image retrieval without a vocabulary tree: a bag of visual words from the scene's own SIFT.

No vocabulary tree ships with pycolmap, and building COLMAP's (``VisualIndex``) takes
minutes, so sequential matching alone sees no loops: a walk that comes back to where it
started is matched only along time, and its map drifts (docs/results.md, "`reloc map`").
Here the words are ``WORDS`` k-means centres (``ITERATIONS`` Lloyd steps, seeded) of
a sample of the images' RootSIFT descriptors; each image is a tf-idf weighted
histogram of its descriptors' nearest words, and images are similar by the cosine
of their histograms. A few seconds for 200 images; ``most_similar`` gives the pairs.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pycolmap

WORDS = 512
SAMPLE_PER_WORD = 40
ITERATIONS = 10
SEED = 0
_CHUNK = 8192


def _root_sift(d_ND: np.ndarray) -> np.ndarray:
    d = np.asarray(d_ND, np.float32)
    return np.sqrt(d / np.maximum(d.sum(axis=1, keepdims=True), 1e-9))


def _nearest(x_ND: np.ndarray, centres_WD: np.ndarray) -> np.ndarray:
    """Index of the nearest centre of each row (chunked, to bound memory)."""
    c2 = (centres_WD**2).sum(axis=1)
    out = np.empty(len(x_ND), np.int64)
    for start in range(0, len(x_ND), _CHUNK):
        x = x_ND[start : start + _CHUNK]
        out[start : start + len(x)] = np.argmin(c2[None] - 2.0 * x @ centres_WD.T, axis=1)
    return out


def vocabulary(descriptors: Sequence[np.ndarray], words: int = WORDS, seed: int = SEED):
    """(W, 128) word centres: k-means of a seeded sample of the RootSIFT descriptors."""
    rng = np.random.default_rng(seed)
    every = np.concatenate([_root_sift(d) for d in descriptors if len(d)])
    words = max(1, min(words, len(every)))
    sample = every[rng.choice(len(every), min(len(every), SAMPLE_PER_WORD * words), replace=False)]
    centres = sample[rng.choice(len(sample), words, replace=False)].copy()
    for _ in range(ITERATIONS):
        assign = _nearest(sample, centres)
        sums = np.zeros_like(centres)
        np.add.at(sums, assign, sample)
        counts = np.bincount(assign, minlength=words)
        filled = counts > 0
        centres[filled] = sums[filled] / counts[filled, None]
    return centres


def histograms(descriptors: Sequence[np.ndarray], centres_WD: np.ndarray) -> np.ndarray:
    """(N, W) word counts of each image's descriptors."""
    out = np.zeros((len(descriptors), len(centres_WD)), np.float64)
    for i, d in enumerate(descriptors):
        if len(d):
            out[i] = np.bincount(_nearest(_root_sift(d), centres_WD), minlength=len(centres_WD))
    return out


def _unit_tfidf(counts_NW: np.ndarray, idf_W: np.ndarray) -> np.ndarray:
    v = counts_NW * idf_W
    return v / np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-12)


def most_similar(
    index_descriptors: Sequence[np.ndarray],
    k: int,
    query_descriptors: Sequence[np.ndarray] | None = None,
    seed: int = SEED,
) -> list[list[int]]:
    """For each query image (default: each indexed image), the positions of its ``k``
    most similar indexed images, best first (an image is never its own match). The
    words and their weights come from the indexed images only."""
    if k <= 0 or not len(index_descriptors):
        return [[] for _ in (query_descriptors or index_descriptors)]
    centres = vocabulary(index_descriptors, seed=seed)
    counts = histograms(index_descriptors, centres)
    idf = np.log(len(counts) / np.maximum((counts > 0).sum(axis=0), 1))
    index = _unit_tfidf(counts, idf)
    self_query = query_descriptors is None
    query = index if self_query else _unit_tfidf(histograms(query_descriptors, centres), idf)
    similarity = query @ index.T
    if self_query:
        np.fill_diagonal(similarity, -np.inf)
    k = min(k, len(index) - (1 if self_query else 0))
    return [list(np.argsort(-row, kind="stable")[:k]) for row in similarity]


def database_descriptors(db_path, image_ids: Sequence[int]) -> list[np.ndarray]:
    """The SIFT descriptors (uint8 rows) of these images in a COLMAP database."""
    db = pycolmap.Database.open(db_path)
    try:
        return [np.asarray(db.read_descriptors(int(i)).data) for i in image_ids]
    finally:
        db.close()
