"""The grasp point from the handle's cluster: shape fits, grip ends, flush recesses."""
