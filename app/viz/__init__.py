"""The viser 3D view of the console (the only package that imports viser): see ``app.viz.scene``."""
