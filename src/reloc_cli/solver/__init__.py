"""Pose solvers: 2D-3D correspondences -> cam_from_world behind one interface.

``solve_pose(xy_N2, xyz_N3, K_33, options, rng, solver="ours")`` with ``solver`` one
of ``SOLVERS``: ``ours`` (P3P hypotheses from sets of 4, vectorised inlier counts,
LM refinement), ``opencv`` (cv2.solvePnPRansac with USAC), ``pycolmap``.
"""

from reloc_cli.solver.base import SOLVERS, PoseEstimate, SolverOptions, solve_pose

__all__ = ["SOLVERS", "PoseEstimate", "SolverOptions", "solve_pose"]
