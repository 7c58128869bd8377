bl_info = {"name": "Stunt Double", "blender": (3, 4, 0), "category": "Animation"}


def register():
    pass


def unregister():
    pass
