"""Scene settings shared by the sidebar and the operators (``scene.bimloc``)."""

import bpy
from bpy.props import BoolProperty, FloatProperty, PointerProperty, StringProperty


class BIMLOC_PG_scene(bpy.types.PropertyGroup):
    intrinsics_path: StringProperty(name="Intrinsics", subtype="FILE_PATH",
                                    description="Camera intrinsics: BIMLoc JSON, OpenCV or ROS YAML")
    background_alpha: FloatProperty(name="Photo opacity", min=0.0, max=1.0, default=0.6)
    project_path: StringProperty(name="Project", subtype="FILE_PATH",
                                 description="BIMLoc project file (TOML) naming the inputs and the steps")
    show_vp_overlay: BoolProperty(name="Show vanishing points", default=True,
                                  description="Overlay the keyframe's vanishing lines in Look Through")


classes = (BIMLOC_PG_scene,)


def register_props():
    bpy.types.Scene.bimloc = PointerProperty(type=BIMLOC_PG_scene)


def unregister_props():
    del bpy.types.Scene.bimloc
