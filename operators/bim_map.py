"""Placeholder replaced below."""
classes = ()
