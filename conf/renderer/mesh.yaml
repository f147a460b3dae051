# Fast CPU rasteriser of the procedural research vessel (z-buffer, flat Lambert
# shading, analytic sea and sky) with every keypoint's pixel and visibility:
# the training-data engine.  >= 200 FPS at 640x480 on 2 CPU cores.
defaults:
  - /schema/renderer/mesh@_here_
  - _self_

supersample: 1
randomize:
  enabled: true         # only used when render() is given a numpy Generator
