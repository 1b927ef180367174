"""Blender operators: read properties, call the engine, write datablocks (through ``convert``)."""
