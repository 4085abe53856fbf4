"""napari plugin (placeholder during setup)."""
