"""The homography group of the equivariance loss: sampling and warping."""
