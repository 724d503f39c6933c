"""reloc: camera relocalization by scene coordinate regression.

Implements Li, Ylioinas, Verbeek, Kannala, "Scene Coordinate Regression with
Angle-Based Reprojection Loss for Camera Relocalization". Importing the package
has no side effects: no torch flags, no threads, no environment changes.
"""

__version__ = "0.1.0"
