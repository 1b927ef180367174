"""View3D › Sidebar › BIMLoc: one panel per workflow step."""

import bpy


class BIMLOC_PT_main(bpy.types.Panel):
    bl_label = "BIMLoc"
    bl_idname = "BIMLOC_PT_main"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "BIMLoc"

    def draw(self, context):
        settings = context.scene.bimloc
        col = self.layout.column()
        col.prop(settings, "intrinsics_path")
        col.operator("bimloc.add_camera", icon="CAMERA_DATA")


classes = (BIMLOC_PT_main,)
