"""What the world is: the layout of a disaster site, its procedural sampling, and its geometry by primitive type."""
