"""Sidebar panels, scene PropertyGroups and add-on preferences."""
