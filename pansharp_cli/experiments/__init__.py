"""What the examples and tests use beside the tool: the procedural scene and the inpainting operator."""
