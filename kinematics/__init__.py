"""The differentiable leg chain: skeletons, FK, IK, calibration, URDF, BVH. Imports nothing of ours."""
