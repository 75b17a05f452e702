"""The door plane: RANSAC, the plane on the mapped leaf or around a box, the normal from the leaf around the handle with its sigma (leaf_normal.py), the leaf edges."""
