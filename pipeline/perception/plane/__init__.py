"""The door plane: RANSAC, the plane on the mapped leaf or around a box, the leaf widened in depth, the leaf edges."""
