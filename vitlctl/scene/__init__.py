"""The ship scene: the procedural vessel and its keypoint components, the camera, the look of sea and sky."""
