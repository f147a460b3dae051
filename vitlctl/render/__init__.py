"""Renderers (config group ``renderer``): ``mesh`` (fast rasteriser with keypoint ground truth) and
``gaussian`` (3D Gaussian Splatting of a standard .ply), plus .ply I/O, export and the render benchmark.

Submodules are imported on use; the schemas are in ``vitlctl.config.renderer`` (light: no numba, no OpenCV).
"""
