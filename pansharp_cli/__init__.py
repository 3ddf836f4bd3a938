"""pansharp: unsupervised pansharpening of satellite tiles (perspective-equivariant imaging)."""

__version__ = "0.1.0"
