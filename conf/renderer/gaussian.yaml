# 3D Gaussian Splatting renderer of a standard INRIA-layout .ply (numba tile
# rasteriser on the CPU; gsplat's CUDA rasteriser where CUDA and gsplat exist).
# Empty ply_path renders the procedural ship turned into Gaussians in memory;
# `vitlctl render export-ply ship.ply` writes the same model to a file, and a
# lab's trained ship drops in with renderer.ply_path=/path/to/point_cloud.ply
# (plus ply_position_in_ship_m / ply_rpy_deg / ply_scale to place it in S).
# The file is checked in full when the config is validated (vitlctl config, fly,
# gui, render): a malformed one, or more than 10 M Gaussians, fails at start
# with one line naming the file and the problem.
defaults:
  - /schema/renderer/gaussian@_here_
  - _self_

ply_path: ""
procedural_gaussians: 200000
backend: auto
background: sea_sky
max_sh_degree: 3
