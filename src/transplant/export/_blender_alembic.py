"""Blender-side script of :func:`transplant.export.alembic.write_abc` (runs inside Blender, not imported by the package).

Run by ``blender -b --factory-startup --python _blender_alembic.py -- ARGS``
or, where Blender's ``bpy`` module is installed, ``python
_blender_alembic.py ARGS``. ARGS: ``REST.obj ANIMATION.pc2 OUT.abc FPS
START N_FRAMES UP_AXIS [CHECK.npz]``.

The rest mesh is imported without an axis conversion (its vertex order
kept), animated by a Mesh Cache modifier playing the PC2 (scene frame
``START + k`` plays frame ``k``) and turned upright for Blender when the
data's up axis is Y; Blender's Alembic exporter then writes the evaluated
mesh of every frame (Alembic is Y up). With ``CHECK.npz`` the written file
is imported back and the world-space vertices of the re-imported object and
of the animated one are saved for every frame (arrays ``abc_k`` and
``cache_k``), with the re-import's faces (vertex indices), its UV layer
count and the UVs of its face corners (``faces``, ``uv_layers``, ``uv``).
"""

import math
import sys

import bpy

argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:]
obj_path, pc2_path, abc_path = argv[0], argv[1], argv[2]
fps, start, n_frames, up_axis = float(argv[3]), int(argv[4]), int(argv[5]), argv[6]
check_path = argv[7] if len(argv) > 7 else None

if not getattr(bpy.app.build_options, "alembic", False):
    sys.exit(f"Error: Blender {bpy.app.version_string} was built without Alembic; install the bpy module (pip install bpy==4.2.0)")

scene = bpy.context.scene
for ob in list(bpy.data.objects):
    bpy.data.objects.remove(ob, do_unlink=True)
scene.render.fps = max(1, round(fps))
scene.render.fps_base = scene.render.fps / fps
scene.frame_start, scene.frame_end = start, start + n_frames - 1


def imported(op, **kw):
    """The one mesh object ``op`` adds to the scene."""
    before = set(bpy.data.objects)
    op(**kw)
    (ob,) = [ob for ob in bpy.data.objects if ob not in before and ob.type == "MESH"]
    return ob


def world_vertices(ob):
    """Evaluated vertices of ``ob`` in world space, (n, 3) as a flat list."""
    deps = bpy.context.evaluated_depsgraph_get()
    ev = ob.evaluated_get(deps)
    me = ev.to_mesh()
    M = ev.matrix_world
    co = [c for v in me.vertices for c in (M @ v.co)]
    ev.to_mesh_clear()
    return co


ob = imported(bpy.ops.wm.obj_import, filepath=obj_path, forward_axis="Y", up_axis="Z")
ob.name = "transplant"
if up_axis == "Y":  # the data's Y up becomes Blender's Z up
    ob.rotation_euler = (math.pi / 2.0, 0.0, 0.0)
cache = ob.modifiers.new("animation", "MESH_CACHE")
cache.cache_format = "PC2"
cache.filepath = pc2_path
cache.frame_start = float(start)
bpy.context.view_layer.update()

bpy.ops.wm.alembic_export(
    filepath=abc_path, start=start, end=start + n_frames - 1, selected=False, uvs=True, normals=True,
    face_sets=False, apply_subdiv=False, export_hair=False, export_particles=False, triangulate=False,
    global_scale=1.0, as_background_job=False, evaluation_mode="RENDER", init_scene_frame_range=False,
)

if check_path:
    import numpy as np

    back = imported(bpy.ops.wm.alembic_import, filepath=abc_path, set_frame_range=False, as_background_job=False)
    me = back.data
    faces = np.array([list(p.vertices) for p in me.polygons])
    uv = np.zeros((len(me.loops), 2))
    if me.uv_layers:
        flat = np.zeros(2 * len(me.loops))
        me.uv_layers[0].data.foreach_get("uv", flat)
        uv = flat.reshape(-1, 2)
    result = {"uv_layers": np.array(len(me.uv_layers)), "faces": faces, "uv": uv.reshape(len(faces), -1, 2)}
    for k in range(n_frames):
        scene.frame_set(start + k)
        result[f"abc_{k}"] = np.array(world_vertices(back)).reshape(-1, 3)
        result[f"cache_{k}"] = np.array(world_vertices(ob)).reshape(-1, 3)
    np.savez(check_path, **result)
