"""The applications over the core: the command line, batch runs (processes or Dask), the main job
and the visual report. The top layer: nothing in core imports it; the add-on calls it."""
