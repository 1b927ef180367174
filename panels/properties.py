"""Scene settings shared by the sidebar and the operators (``scene.bimloc``)."""

import bpy
from bpy.props import BoolProperty, FloatProperty, PointerProperty, StringProperty


def _update_camera_backgrounds(settings, context):
    """Apply the photo opacity and the VP overlay switch to every BIMLoc camera background at once."""
    for cam in bpy.data.cameras:
        for bg in cam.background_images:
            slot = bg.image.get("bimloc_slot") if bg.image is not None else None
            if slot == "bimloc_photo":
                bg.alpha = settings.background_alpha
            elif slot == "bimloc_vp":
                bg.show_background_image = settings.show_vp_overlay


class BIMLOC_PG_scene(bpy.types.PropertyGroup):
    intrinsics_path: StringProperty(name="Intrinsics", subtype="FILE_PATH",
                                    description="Camera intrinsics: BIMLoc JSON, OpenCV or ROS YAML")
    background_alpha: FloatProperty(name="Photo opacity", min=0.0, max=1.0, default=0.6,
                                    update=_update_camera_backgrounds)
    project_path: StringProperty(name="Project", subtype="FILE_PATH",
                                 description="BIMLoc project file (TOML) naming the inputs and the steps")
    show_vp_overlay: BoolProperty(name="Show vanishing points", default=True,
                                  description="Overlay the keyframe's vanishing lines in Look Through",
                                  update=_update_camera_backgrounds)


classes = (BIMLOC_PG_scene,)


def register_props():
    bpy.types.Scene.bimloc = PointerProperty(type=BIMLOC_PG_scene)


def unregister_props():
    del bpy.types.Scene.bimloc
