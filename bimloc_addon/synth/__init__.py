"""Synthetic scenes with ground truth: ``python -m bimloc_addon synth --preset corridor|cctv|large``.

The world is first described in the engine (``world.py``: axis-aligned boxes per IFC product, metres,
BIM frame Z up), written as IFC4 (``ifc_write.py``), then triangulated back from the written IFC with
``bim.model.load_model`` so the renders and the IFC agree exactly. The as-built world is the as-planned
mesh plus deliberate deviations (an element moved, clutter not in the BIM), all recorded in
``manifest.json``. Images are rendered by Blender (``operators/blender_render.py``), handed in as
``render_views`` by the front door; depth and LiDAR come from open3d raycasting of the as-built mesh.
"""
