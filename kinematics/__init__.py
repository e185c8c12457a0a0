"""kinematics: Pinocchio model checks, mink IK refinement and casadi smoothing of joint plans."""
