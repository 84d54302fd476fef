"""Pipeline stages and everything that touches files or Blender."""
