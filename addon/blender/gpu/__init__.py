"""Drawing morphed reflections with Blender's gpu module (offscreen and in the viewport)."""
