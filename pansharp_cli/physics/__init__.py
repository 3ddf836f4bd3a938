"""The forward physics: MTF and its estimate, decimation and its adjoint, SRF, noise, resampling."""
