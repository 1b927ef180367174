"""Blender operators: read properties, call the engine, write datablocks (through ``convert``)."""


def engine_tools():
    """The Blender layer's side of the front door: the tools the engine is handed as arguments."""
    from ..bimloc_addon.blender_bridge import BlenderTools
    from .blender_render import render_views
    from .import_ifc import import_to_blend
    from .report import save_project_blend

    return BlenderTools(render_views=render_views, import_to_blend=import_to_blend,
                        save_project_blend=save_project_blend)
