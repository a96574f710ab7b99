"""Blender script: import exported animation files and dump evaluated vertices.

Run headless:
    blender -b --factory-startup --python evaluate_exports.py -- OUT.npz FPS FRAMES OBJ PC2 MDD USD GLB

FRAMES is a comma-separated list of scene frames. For each client the
evaluated (modifiers and shape keys applied) vertex coordinates in object
space are saved as OUT.npz arrays ``<client>_<frame>``:
``pc2`` and ``mdd`` are rest.obj with a Mesh Cache modifier (frame start 0),
``usd`` is the USD import (Mesh Sequence Cache; skipped, with
``has_usd`` False, when Blender was built without USD), ``glb`` the glTF import
(shape keys with an animated action).
"""

import sys
import warnings

import bpy
import numpy as np

# Blender 3.4's glTF importer uses ``np.bool``, which NumPy 1.24 (Debian 12's
# python3-numpy) removed and NumPy 2 brought back; alias it for the importer.
with warnings.catch_warnings():
    warnings.simplefilter("ignore")
    if not hasattr(np, "bool"):
        np.bool = bool

argv = sys.argv[sys.argv.index("--") + 1:]
out, fps, frames = argv[0], int(argv[1]), [int(f) for f in argv[2].split(",")]
obj_path, pc2_path, mdd_path, usd_path, glb_path = argv[3:8]

scene = bpy.context.scene
for ob in list(bpy.data.objects):
    bpy.data.objects.remove(ob, do_unlink=True)
scene.render.fps = fps
scene.render.fps_base = 1.0


def new_objects(op, **kw):
    before = set(bpy.data.objects)
    op(**kw)
    return [ob for ob in bpy.data.objects if ob not in before and ob.type == "MESH"]


def evaluated(ob):
    deps = bpy.context.evaluated_depsgraph_get()
    ev = ob.evaluated_get(deps)
    me = ev.to_mesh()
    co = np.empty(len(me.vertices) * 3)
    me.vertices.foreach_get("co", co)
    ev.to_mesh_clear()
    return co.reshape(-1, 3)


clients = {}
for name, path, fmt in (("pc2", pc2_path, "PC2"), ("mdd", mdd_path, "MDD")):
    (ob,) = new_objects(bpy.ops.wm.obj_import, filepath=obj_path, forward_axis="Y", up_axis="Z")
    ob.name = name
    mod = ob.modifiers.new("cache", "MESH_CACHE")
    mod.cache_format = fmt
    mod.filepath = path
    mod.frame_start = 0.0  # scene frame k plays sample k
    clients[name] = ob
    if name == "pc2":
        clients["obj_uv_layers"] = len(ob.data.uv_layers)
# Blender builds without USD (Debian's, for one) have no USD importer
has_usd = bool(getattr(bpy.app.build_options, "usd", False)) and hasattr(bpy.ops.wm, "usd_import")
if has_usd:
    (clients["usd"],) = new_objects(bpy.ops.wm.usd_import, filepath=usd_path)
(clients["glb"],) = new_objects(bpy.ops.import_scene.gltf, filepath=glb_path)

result = {"obj_uv_layers": np.array(clients.pop("obj_uv_layers")), "has_usd": np.array(has_usd)}
if has_usd:
    result["usd_uv_layers"] = np.array(len(clients["usd"].data.uv_layers))
result["glb_shape_keys"] = np.array(len(clients["glb"].data.shape_keys.key_blocks) if clients["glb"].data.shape_keys else 0)
for f in frames:
    scene.frame_set(f)
    for name, ob in clients.items():
        result[f"{name}_{f}"] = evaluated(ob)
np.savez(out, **result)
print("evaluate_exports: wrote", out, "objects:", {k: len(v.data.vertices) for k, v in clients.items()})
