"""Walking a raster in windows with halos, in bounded memory."""
