"""Synthetic indoor scenes with exact geometry, written in the 7-Scenes layout.

``writer.render_dataset(out, config.SynthConfig(...))`` writes a whole dataset;
``render.build_scene`` + ``render.render_frame`` render single views (tests, benchmarks).
"""
