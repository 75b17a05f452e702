"""Frame selection: which frames of a capture are sharp, still and exposed well enough to use."""
