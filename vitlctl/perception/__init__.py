"""TNN-MO pose estimator: network, training, keypoints to a pose fix, the flight node, export and evaluation."""
