"""Each clusterer finds a planted cluster among clutter; DBSCAN back ends agree (the numpy grid
back end, the default, gives the KD-tree's radius pairs, components and labels)."""

import numpy as np
import pytest

from pipeline.perception.cluster.clustering import (CLUSTERERS, ClusterConfig, cluster_points, connected_components,
                                           dbscan_grid, dbscan_kdtree, radius_pairs)


def _planted(seed: int):
    """A 12 cm x 2 cm cylinder-ish handle cloud (big) + a small blob + sparse noise, 5 cm apart."""
    rng = np.random.default_rng(seed)
    t = rng.uniform(0, 0.12, 3000)
    phi = rng.uniform(0, np.pi, 3000)
    handle = np.stack([t, 0.01 * np.cos(phi), 0.06 + 0.01 * np.sin(phi)], 1)
    blob = rng.normal(size=(400, 3)) * 0.004 + [0.06, 0.08, 0.03]
    noise = rng.uniform([-0.1, -0.1, 0.0], [0.25, 0.2, 0.1], size=(60, 3))
    points = np.vstack([handle, blob, noise])
    truth = np.zeros(len(points), bool)
    truth[:3000] = True
    return points, truth


@pytest.mark.parametrize("method", CLUSTERERS)
def test_each_clusterer_finds_the_planted_cluster(method):
    points, truth = _planted(0)
    # K-Means / EM need K: one component per surface (handle, blob); noise joins either
    res = cluster_points(points, ClusterConfig(method=method, n_clusters=2, seed=0))
    precision = (res.mask & truth).sum() / max(res.mask.sum(), 1)
    recall = (res.mask & truth).sum() / truth.sum()
    assert precision > 0.9 and recall > 0.9, (method, precision, recall)


@pytest.mark.parametrize("backend", ["grid", "kdtree", "sklearn", "open3d"])
def test_dbscan_backends_agree(backend):
    points, truth = _planted(1)
    res = cluster_points(points, ClusterConfig(dbscan_backend=backend))
    assert (res.mask == truth).mean() > 0.97


def test_kdtree_dbscan_matches_sklearn_labels():
    from sklearn.cluster import DBSCAN
    from sklearn.metrics import adjusted_rand_score

    points, _ = _planted(2)
    points = points[::5]
    ours = dbscan_kdtree(points, 0.01, 4)
    ref = DBSCAN(eps=0.01, min_samples=4).fit_predict(points)
    np.testing.assert_array_equal(ours == -1, ref == -1)
    assert adjusted_rand_score(ref, ours) > 0.99


@pytest.mark.parametrize("seed", range(3))
def test_grid_radius_pairs_and_dbscan_equal_the_kdtree_ones(seed):
    from scipy.spatial import cKDTree

    points, _ = _planted(seed)
    points = points[np.random.default_rng(seed).permutation(len(points))] - [0.3, -0.2, 0.1]  # negative cells too
    for r in (0.004, 0.012):
        ours = radius_pairs(points, r)
        ref = cKDTree(points).query_pairs(r, output_type="ndarray")
        assert (ours[:, 0] < ours[:, 1]).all()
        assert {tuple(p) for p in ours} == {tuple(sorted(p)) for p in ref} and len(ours) == len(ref)
    np.testing.assert_array_equal(dbscan_grid(points, 0.01, 4), dbscan_kdtree(points, 0.01, 4))
    assert ClusterConfig().dbscan_backend == "grid"


def test_connected_components_label_each_node_with_its_smallest_member():
    edges = np.array([[5, 3], [3, 9], [1, 2], [7, 8], [8, 2]])
    labels = connected_components(10, edges)
    np.testing.assert_array_equal(labels, [0, 1, 1, 3, 4, 3, 6, 1, 1, 3])
    np.testing.assert_array_equal(connected_components(3, np.zeros((0, 2), int)), [0, 1, 2])
    assert radius_pairs(np.zeros((1, 3)), 0.01).shape == (0, 2)


def test_empty_and_bad_input():
    res = cluster_points(np.zeros((0, 3)))
    assert res.largest == -1 and res.mask.shape == (0,)
    with pytest.raises(ValueError, match="clusterer"):
        ClusterConfig(method="hdbscan")
    with pytest.raises(ValueError, match="points"):
        cluster_points(np.zeros((5, 2)))
