"""Clustering the off-plane points in the handle box: DBSCAN, K-Means, OPTICS, EM (Gaussian mixture).

All clusterers work on voxel centroids (``voxel_m`` grid) rather than on every point: a handle
at 0.4 m has ~10^4 depth points whose pairwise neighbourhoods make DBSCAN slow, while its
~10^2-10^3 occupied voxels carry the same connectivity. Labels are mapped back to every point,
so the largest cluster's mask is over the input points. The voxel size is well below the
DBSCAN radius, so DBSCAN's result on voxels matches the one on points up to the voxel size.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["CLUSTERERS", "DBSCAN_BACKENDS", "ClusterConfig", "ClusterResult", "cluster_points", "dbscan_grid",
           "dbscan_kdtree", "radius_pairs", "connected_components", "voxelize"]

CLUSTERERS = ("dbscan", "kmeans", "optics", "em")
DBSCAN_BACKENDS = ("grid", "kdtree", "sklearn", "open3d")


@dataclass(frozen=True)
class ClusterConfig:
    """Clusterer choice and parameters.

    method: one of CLUSTERERS.
    voxel_m: voxel edge [m] for the centroid grid (0 disables voxelisation).
    dbscan_eps_m: DBSCAN / OPTICS neighbourhood radius [m].
    dbscan_min_samples: DBSCAN / OPTICS core-point count (in voxels).
    n_clusters: K for K-Means and EM (the largest component is the handle).
    dbscan_backend: "grid" (numpy cell-hashed radius graph + connected components: the same
        DBSCAN, no scipy import), "kdtree" (scipy KD-tree radius graph), "sklearn" or "open3d".
    seed: random state for K-Means / EM initialisation.
    """

    method: str = "dbscan"
    voxel_m: float = 0.003
    dbscan_eps_m: float = 0.012
    dbscan_min_samples: int = 3
    n_clusters: int = 2
    dbscan_backend: str = "grid"
    seed: int = 0

    def __post_init__(self) -> None:
        if self.method not in CLUSTERERS:
            raise ValueError(f"clusterer: must be one of {CLUSTERERS}, got {self.method!r}")
        if self.dbscan_backend not in DBSCAN_BACKENDS:
            raise ValueError(f"dbscan_backend: must be one of {DBSCAN_BACKENDS}, got {self.dbscan_backend!r}")
        if self.voxel_m < 0 or self.dbscan_eps_m <= 0:
            raise ValueError("voxel_m / dbscan_eps_m: must be >= 0 / > 0 m")
        if self.n_clusters < 1:
            raise ValueError(f"n_clusters: must be >= 1, got {self.n_clusters}")


@dataclass(frozen=True)
class ClusterResult:
    """labels (N,) int per input point (-1 noise); largest the label with most points (-1 if
    none); mask (N,) bool of the largest cluster; n_clusters found."""

    labels: np.ndarray
    largest: int
    mask: np.ndarray
    n_clusters: int


def voxelize(points: np.ndarray, voxel_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Voxel centroids (V, 3), per-point voxel index (N,), points per voxel (V,)."""
    if voxel_m <= 0:
        return points, np.arange(len(points)), np.ones(len(points), dtype=int)
    ijk = np.floor(points / voxel_m).astype(np.int64)
    ijk -= ijk.min(axis=0)
    dims = ijk.max(axis=0) + 1
    keys = (ijk[:, 0] * dims[1] + ijk[:, 1]) * dims[2] + ijk[:, 2]  # one int per voxel: a 1-D unique
    _, inverse, counts = np.unique(keys, return_inverse=True, return_counts=True)
    sums = np.zeros((len(counts), 3))
    for k in range(3):
        sums[:, k] = np.bincount(inverse, weights=points[:, k], minlength=len(counts))
    return sums / counts[:, None], inverse, counts


# the 13 neighbour cells "after" a cell in lexicographic order, and the cell itself: every pair of
# neighbouring cells is visited once
_HALF_OFFSETS = np.array([(0, 0, 0)] + [(i, j, k) for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1)
                                        if (i, j, k) > (0, 0, 0)], dtype=np.int64)


def radius_pairs(points: np.ndarray, r: float) -> np.ndarray:
    """All pairs (M, 2) int64 [i, j], i < j, of points (N, 3) at most ``r`` apart (as scipy's
    ``cKDTree.query_pairs``), with numpy alone: points hashed to cells of side r, each cell paired
    with itself and its 13 forward neighbours, candidate pairs enumerated per cell pair.

    All 14 neighbour offsets are enumerated in one batch (offset-major, so the pairs come in the
    order of one pass per offset), and distances are taken on the cell-sorted coordinates, one
    contiguous column each: gathering (N, 3) rows by index was 40 % of the time."""
    n = len(points)
    if n < 2:
        return np.zeros((0, 2), dtype=np.int64)
    cell = np.floor(points / r).astype(np.int64)
    cell -= cell.min(axis=0) - 1  # >= 1: the -1 offsets stay non-negative
    dims = cell.max(axis=0) + 2
    key = (cell[:, 0] * dims[1] + cell[:, 1]) * dims[2] + cell[:, 2]
    order = np.argsort(key, kind="stable")
    ukeys, starts, counts = np.unique(key[order], return_index=True, return_counts=True)
    shifts = _HALF_OFFSETS @ np.array([dims[1] * dims[2], dims[2], 1])
    neighbour = ukeys[None, :] + shifts[:, None]  # (14, U): offset 0 (the cell itself) first
    pos = np.minimum(np.searchsorted(ukeys, neighbour), len(ukeys) - 1)
    offset_of, a_cells = np.nonzero(ukeys[pos] == neighbour)
    b_cells = pos[offset_of, a_cells]
    nb_ = counts[b_cells]
    total = counts[a_cells] * nb_
    which = np.repeat(np.arange(len(a_cells)), total)
    within = np.arange(int(total.sum())) - np.repeat(np.cumsum(total) - total, total)
    ia = starts[a_cells][which] + within // nb_[which]
    ib = starts[b_cells][which] + within % nb_[which]
    keep = (offset_of[which] != 0) | (ia < ib)  # within a cell, each pair once
    sorted_xyz = points[order].T.copy()
    d2 = np.zeros(len(ia))
    for coord in sorted_xyz:
        d2 += (coord[ia] - coord[ib]) ** 2
    close = keep & (d2 <= r * r)
    i, j = order[ia[close]], order[ib[close]]
    return np.stack([np.minimum(i, j), np.maximum(i, j)], axis=1)


def connected_components(n: int, edges: np.ndarray) -> np.ndarray:
    """Component label (n,) of each node of an undirected graph with edges (M, 2): the smallest
    node index in its component (hooking of roots + pointer jumping, numpy only)."""
    parent = np.arange(n)
    if len(edges) == 0:
        return parent
    a, b = edges[:, 0], edges[:, 1]
    while True:
        pa, pb = parent[a], parent[b]
        differ = pa != pb
        if not np.any(differ):
            return parent
        lo, hi = np.minimum(pa, pb)[differ], np.maximum(pa, pb)[differ]
        np.minimum.at(parent, hi, lo)  # hook each root to its smallest neighbouring root
        while True:  # jump until every node points at its root
            grand = parent[parent]
            if np.array_equal(grand, parent):
                break
            parent = grand


def dbscan_grid(points: np.ndarray, eps_m: float, min_samples: int) -> np.ndarray:
    """DBSCAN labels (N,) (-1 noise) with numpy alone (no scipy import: ~0.5 s of a cold start):
    the same core points and clusters as ``dbscan_kdtree`` / scikit-learn; a border point joins
    the cluster of its core neighbour with the smallest index."""
    n = len(points)
    pairs = radius_pairs(points, eps_m)
    degree = np.bincount(pairs.reshape(-1), minlength=n) + 1
    core = degree >= min_samples
    labels = np.full(n, -1, dtype=int)
    if not np.any(core):
        return labels
    comp = connected_components(n, pairs[core[pairs[:, 0]] & core[pairs[:, 1]]])
    _, core_labels = np.unique(comp[core], return_inverse=True)
    labels[core] = core_labels
    border = np.full(n, n, dtype=np.int64)  # smallest core neighbour of each non-core point
    a, b = pairs[:, 0], pairs[:, 1]
    for src, dst in ((a, b), (b, a)):
        sel = ~core[src] & core[dst]
        np.minimum.at(border, src[sel], dst[sel])
    has = border < n
    labels[has] = labels[border[has]]
    return labels


def dbscan_kdtree(points: np.ndarray, eps_m: float, min_samples: int) -> np.ndarray:
    """DBSCAN labels (N,) (-1 noise): core points have >= min_samples neighbours within eps
    (themselves included, as in scikit-learn); clusters are the connected components of the
    core points' eps-graph; a border point joins the cluster of its first core neighbour."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    n = len(points)
    pairs = cKDTree(points).query_pairs(eps_m, output_type="ndarray")
    degree = np.bincount(pairs.reshape(-1), minlength=n) + 1
    core = degree >= min_samples
    labels = np.full(n, -1, dtype=int)
    if not np.any(core):
        return labels
    both = core[pairs[:, 0]] & core[pairs[:, 1]]
    cp = pairs[both]
    graph = coo_matrix((np.ones(len(cp)), (cp[:, 0], cp[:, 1])), shape=(n, n))
    _, comp = connected_components(graph, directed=False)
    _, core_labels = np.unique(comp[core], return_inverse=True)
    labels[core] = core_labels
    # border points: non-core with a core neighbour
    a, b = pairs[:, 0], pairs[:, 1]
    for src, dst in ((a, b), (b, a)):
        sel = ~core[src] & core[dst] & (labels[src] < 0)
        labels[src[sel]] = labels[dst[sel]]
    return labels


def _labels_on(centroids: np.ndarray, weights: np.ndarray, config: ClusterConfig) -> np.ndarray:
    n = len(centroids)
    if config.method == "dbscan":
        if config.dbscan_backend == "grid":
            return dbscan_grid(centroids, config.dbscan_eps_m, config.dbscan_min_samples)
        if config.dbscan_backend == "kdtree":
            return dbscan_kdtree(centroids, config.dbscan_eps_m, config.dbscan_min_samples)
        if config.dbscan_backend == "open3d":
            import open3d as o3d

            cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(centroids))
            return np.asarray(cloud.cluster_dbscan(config.dbscan_eps_m, config.dbscan_min_samples, False))
        from sklearn.cluster import DBSCAN

        return DBSCAN(eps=config.dbscan_eps_m, min_samples=config.dbscan_min_samples).fit_predict(centroids)
    if config.method == "optics":
        from sklearn.cluster import OPTICS

        min_samples = max(2, min(config.dbscan_min_samples, n))
        return OPTICS(min_samples=min_samples, max_eps=config.dbscan_eps_m, cluster_method="dbscan",
                      eps=config.dbscan_eps_m).fit_predict(centroids)
    k = min(config.n_clusters, n)
    if config.method == "kmeans":
        from sklearn.cluster import KMeans

        return KMeans(n_clusters=k, n_init=3, random_state=config.seed).fit_predict(centroids, sample_weight=weights)
    from sklearn.mixture import GaussianMixture

    gm = GaussianMixture(n_components=k, covariance_type="full", random_state=config.seed, reg_covar=1e-6)
    return gm.fit_predict(centroids)


def cluster_points(points: np.ndarray, config: ClusterConfig = ClusterConfig()) -> ClusterResult:
    """Cluster points (N, 3) [m]; the largest cluster (by point count) is the handle."""
    points = np.asarray(points, dtype=float)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points: expected shape (N, 3), got {points.shape}")
    n = len(points)
    if n == 0:
        return ClusterResult(np.zeros(0, int), -1, np.zeros(0, bool), 0)
    centroids, inverse, counts = voxelize(points, config.voxel_m)
    if len(centroids) < 2:
        labels = np.zeros(n, dtype=int)
        return ClusterResult(labels, 0, np.ones(n, bool), 1)
    if config.method == "dbscan" and config.dbscan_backend in ("grid", "kdtree"):
        voxel_labels = np.asarray(_labels_on(centroids, counts.astype(float), config), dtype=int)
    else:
        # scikit-learn's OpenMP/BLAS pools spin badly on a small, shared machine (K-Means on 10^3
        # points: ~1.5 s with the default pools vs ~20 ms single-threaded): run it single-threaded
        from threadpoolctl import threadpool_limits

        with threadpool_limits(1):
            voxel_labels = np.asarray(_labels_on(centroids, counts.astype(float), config), dtype=int)
    labels = voxel_labels[inverse]
    valid = labels >= 0
    if not np.any(valid):
        return ClusterResult(labels, -1, np.zeros(n, bool), 0)
    ids, sizes = np.unique(labels[valid], return_counts=True)
    largest = int(ids[np.argmax(sizes)])
    return ClusterResult(labels, largest, labels == largest, int(len(ids)))
