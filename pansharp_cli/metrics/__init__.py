"""Every quality index once, with its convention, and their tiled accumulation over a scene."""
