"""Blender script: the user's original target file driven by an exported point cache.

Run headless:
    blender -b --factory-startup --python original_target.py -- OUT.npz FRAME RENDER KIND:TARGET:PC2 [KIND:TARGET:PC2 ...]

For each ``KIND:TARGET:PC2`` (KIND ``obj``, ``ply`` or ``glb``) the target
file is imported as it is, a Mesh Cache modifier reads the PC2 (frame start
0; for a glb, whose importer turns glTF's +Y up into Blender's +Z up in the
vertex coordinates, with the cache's axes Forward +Z, Up -Y), and scene frame
FRAME is evaluated. OUT.npz gets, per KIND: ``<kind>_co`` the evaluated
vertices, ``<kind>_loop_vertex`` each face corner's vertex, ``<kind>_loop_uv``
each corner's UV (None-filled when the import has no UV map),
``<kind>_loop_start`` and ``<kind>_loop_total`` of each face. Objects with a
texture in their material are rendered with Workbench in texture colours
(flat light) into ``RENDER_<kind>.png``, 160 x 120 pixels, framed on the
evaluated object and looking at the file's +Z side.
"""

import math
import sys
import warnings

import bpy
import numpy as np
from mathutils import Vector

# Blender 3.4's glTF importer uses ``np.bool`` (see evaluate_exports.py)
with warnings.catch_warnings():
    warnings.simplefilter("ignore")
    if not hasattr(np, "bool"):
        np.bool = bool

argv = sys.argv[sys.argv.index("--") + 1:]
out, frame, render_stem, specs = argv[0], int(argv[1]), argv[2], argv[3:]
scene = bpy.context.scene
for ob in list(bpy.data.objects):
    bpy.data.objects.remove(ob, do_unlink=True)


def imported(kind, path):
    before = set(bpy.data.objects)
    if kind == "obj":
        bpy.ops.wm.obj_import(filepath=path, forward_axis="Y", up_axis="Z")
    elif kind == "ply":
        bpy.ops.import_mesh.ply(filepath=path)
    else:
        bpy.ops.import_scene.gltf(filepath=path)
    (ob,) = [o for o in bpy.data.objects if o not in before and o.type == "MESH"]
    return ob


def has_texture(ob):
    return any(n.type == "TEX_IMAGE" and n.image for s in ob.material_slots if s.material and s.material.node_tree
               for n in s.material.node_tree.nodes)


def render(ob, path, direction):
    """Workbench, texture colours, flat light, the camera framed on the evaluated object, looking from ``direction``."""
    for other in bpy.data.objects:
        other.hide_render = other is not ob and other.type == "MESH"
    deps = bpy.context.evaluated_depsgraph_get()
    ev = ob.evaluated_get(deps)
    pts = [ev.matrix_world @ v.co for v in ev.data.vertices]
    lo = Vector([min(p[i] for p in pts) for i in range(3)])
    hi = Vector([max(p[i] for p in pts) for i in range(3)])
    centre, radius = (lo + hi) / 2, (hi - lo).length / 2
    cam_data = bpy.data.cameras.new("cam")
    cam = bpy.data.objects.new("cam", cam_data)
    scene.collection.objects.link(cam)
    cam.location = centre + Vector(direction).normalized() * radius / math.sin(cam_data.angle / 2) * 1.1
    cam.rotation_euler = (centre - cam.location).to_track_quat("-Z", "Y").to_euler()
    scene.camera = cam
    scene.render.engine = "BLENDER_WORKBENCH"
    scene.display.shading.light = "FLAT"
    scene.display.shading.color_type = "TEXTURE"
    scene.view_settings.view_transform = "Standard"
    scene.render.resolution_x, scene.render.resolution_y, scene.render.resolution_percentage = 160, 120, 100
    scene.render.film_transparent = False
    scene.render.filepath = path
    bpy.ops.render.render(write_still=True)


result = {}
objects = []
for spec in specs:
    kind, target, pc2 = spec.split(":", 2)
    ob = imported(kind, target)
    mod = ob.modifiers.new("cache", "MESH_CACHE")
    mod.cache_format = "PC2"
    mod.filepath = pc2
    mod.frame_start = 0.0
    if kind == "glb":
        mod.forward_axis, mod.up_axis = "POS_Z", "NEG_Y"
    objects.append((kind, ob))

scene.frame_set(frame)
deps = bpy.context.evaluated_depsgraph_get()
for kind, ob in objects:
    ev = ob.evaluated_get(deps)
    me = ev.to_mesh()
    co = np.empty(len(me.vertices) * 3)
    me.vertices.foreach_get("co", co)
    lv = np.empty(len(me.loops), dtype=np.int64)
    me.loops.foreach_get("vertex_index", lv)
    uv = np.full(len(me.loops) * 2, np.nan)
    if me.uv_layers.active is not None:
        me.uv_layers.active.data.foreach_get("uv", uv)
    start = np.empty(len(me.polygons), dtype=np.int64)
    total = np.empty(len(me.polygons), dtype=np.int64)
    me.polygons.foreach_get("loop_start", start)
    me.polygons.foreach_get("loop_total", total)
    result.update({f"{kind}_co": co.reshape(-1, 3), f"{kind}_loop_vertex": lv, f"{kind}_loop_uv": uv.reshape(-1, 2),
                   f"{kind}_loop_start": start, f"{kind}_loop_total": total, f"{kind}_textured": np.array(has_texture(ob))})
    ev.to_mesh_clear()
for kind, ob in objects:
    if has_texture(ob):  # from the file's +Z side (the glTF importer turns the file's +Z into Blender's -Y)
        render(ob, f"{render_stem}_{kind}.png", (0.25, -1.0, 0.3) if kind == "glb" else (0.25, -0.3, 1.0))
np.savez(out, **result)
print("original_target: wrote", out, {k: len(ob.data.vertices) for k, ob in objects})
