"""Files: reading and writing rasters (radiometry, pairing, alignment), layouts of tile folders, previews, safe writes."""
