"""The live attack run of issue 25's table against a server on loopback (``python -m app.attack``, make attack);
the hostile files come from pipeline.io.hostile."""
