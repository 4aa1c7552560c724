"""Scene model and loaders."""
