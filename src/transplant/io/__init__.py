"""Reading and writing meshes, point clouds, assets, captures; input checks.

* :mod:`.asset`: the target asset as it was given: its file's vertices, face
  corners, material and texture; ``Material``, ``ObjData``, ``Asset``,
  ``Corners``, ``read_obj``, ...
* :mod:`.capture`: real captures as scans: capture file formats, depth
  cameras, and the conversion into the pipeline's frame; ``read_capture``,
  ``is_capture_file``, ``count_points``, ``ply_has_faces``,
  ``read_mesh_scan``, ...
* :mod:`.inputs`: start-up checks of the user's input files: readable, in a
  supported format, of a usable size and shape; ``unreadable``,
  ``check_folder``, ``ply_element_count``, ``inspect_points``,
  ``inspect_depth_image``, ...
* :mod:`.meshio`: reading and writing meshes and point clouds; natural frame
  ordering; ``Mesh``, ``PointSet``, ``natural_key``, ``OutputError``,
  ``output_error``, ...

Reached from here too: ``Mesh``, ``PointSet``, ``natural_key``,
``atomic_path``, ``read_mesh``, ``load_trimesh``, ``PlyMesh``,
``read_ply_mesh``, ``write_mesh``, ``read_points``, ``write_points``,
``read_asset`` (imported on first use, PEP 562: importing the subpackage loads
none of its modules).
"""

from .._util.lazy import lazy_names

#: public name -> the module of this subpackage that defines it (imported on first use, PEP 562)
_API = {
    "Mesh": "meshio",
    "PointSet": "meshio",
    "natural_key": "meshio",
    "atomic_path": "meshio",
    "read_mesh": "meshio",
    "load_trimesh": "meshio",
    "PlyMesh": "meshio",
    "read_ply_mesh": "meshio",
    "write_mesh": "meshio",
    "read_points": "meshio",
    "write_points": "meshio",
    "read_asset": "asset",
}

__all__ = list(_API)


__getattr__, __dir__ = lazy_names(__name__, _API)
