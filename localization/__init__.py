"""Landmark-based stereo self-localization (Bais et al.): rig, estimators, uncertainty.

Pure numpy (OpenCV only in :mod:`localization.vision`); usable on a real robot.
"""
from .geometry import angle_residual, pose_residual, robot_to_world, world_to_robot, wrap_angle
from .rig import StereoRig
from .estimate import PoseEstimate
from .metrics import (average_nees_band, chi2_gate, chi2_median, gate_coverage, mahalanobis2,
                      nees, nis, sigma_coverage)
from .propagation import MonteCarloEstimate, monte_carlo, unscented
from .single import single_landmark_jacobian, single_landmark_pose
from .triangulation import triangulate, triangulation_jacobian
from .two import two_landmark_jacobian, two_landmark_pose

__all__ = ["StereoRig", "wrap_angle", "angle_residual", "pose_residual", "world_to_robot",
           "robot_to_world", "PoseEstimate", "triangulate", "triangulation_jacobian",
           "single_landmark_pose", "single_landmark_jacobian", "two_landmark_pose",
           "two_landmark_jacobian", "unscented", "monte_carlo", "MonteCarloEstimate", "nees", "nis",
           "mahalanobis2", "chi2_gate", "chi2_median", "average_nees_band", "gate_coverage",
           "sigma_coverage"]

from .globalfix import Fix, best_fix, fix_candidates, global_fix  # noqa: E402
from .ekf import EKFTracker  # noqa: E402
from .active import best_pan, nearest_landmark_pan  # noqa: E402
from .pipeline import LocalizationPipeline  # noqa: E402
from .visibility import visible  # noqa: E402

__all__ += ["Fix", "best_fix", "fix_candidates", "global_fix", "EKFTracker", "best_pan",
            "nearest_landmark_pan", "LocalizationPipeline", "visible"]
