"""Blender-side glue: properties, rig sampling, baking and the CLI command."""
