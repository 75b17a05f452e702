"""Fusing the per-frame estimates in W."""
