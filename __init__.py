"""BIMLoc, the Blender extension: register() / unregister() — the only place that lists what registers.

Each Blender-layer module below exposes ``classes`` (registered in order) and optionally ``menus``
(pairs of a menu type name and a draw function) plus ``register_props()`` / ``unregister_props()`` for
properties attached to Blender types.
"""

import importlib

_MODULES = (
    "panels.properties",
    "panels.state",
    "panels.preferences",
    "operators.camera",
    "operators.import_ifc",
    "operators.identify_element",
    "operators.bim_map",
    "operators.look_through",
    "operators.render_keyframes",
    "operators.refine_poses",
    "operators.report",
    "operators.objects",
    "operators.live_objects",
    "operators.import_cloud",
    "operators.import_trajectory",
    "operators.align",
    "operators.localize_lidar",
    "panels.sidebar",
)


def _modules():
    return [importlib.import_module(f".{name}", __package__) for name in _MODULES]


def register():
    import bpy

    for mod in _modules():
        for cls in getattr(mod, "classes", ()):
            bpy.utils.register_class(cls)
        if hasattr(mod, "register_props"):
            mod.register_props()
        for menu, draw in getattr(mod, "menus", ()):
            getattr(bpy.types, menu).append(draw)


def unregister():
    import bpy

    for mod in reversed(_modules()):
        for menu, draw in getattr(mod, "menus", ()):
            getattr(bpy.types, menu).remove(draw)
        if hasattr(mod, "unregister_props"):
            mod.unregister_props()
        for cls in reversed(getattr(mod, "classes", ())):
            bpy.utils.unregister_class(cls)


def engine_tools():
    """What the engine's front door (``blender_bridge``) hands the engine: see ``operators.engine_tools``."""
    from .operators import engine_tools as tools

    return tools()
