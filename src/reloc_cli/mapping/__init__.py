"""`reloc map`: a video or a folder of photos, without poses, -> a dataset `prepare` reads.

pycolmap does the reconstruction (features, matching, incremental or global
mapping, undistortion); this package chooses frames, sets up cameras, gives
the model a scale and a frame, and writes the dataset (``data.map_dataset``).
``mapping.pipeline.map_scene(MapConfig(...))`` is what the CLI calls; this package
imports nothing itself, so that readers of its dataset stay light.
"""
