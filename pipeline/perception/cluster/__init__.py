"""Clustering the off-plane points in the handle box (DBSCAN, k-means, OPTICS, EM)."""
