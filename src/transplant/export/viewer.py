"""An offline HTML page that plays exported glb animations side by side.

:func:`write_viewer` writes a directory that opens from disk (``file://``)
without a network or a server:

- ``index.html``: one view per model, each framed on its own model over all
  its frames, all playing on one clock with a play/pause button and a time
  slider; drag to orbit, scroll to zoom;
- ``models.js``: the glb files, base64-encoded in a script (browsers refuse
  to ``fetch`` ``file://`` URLs, but load classic scripts beside the page);
- ``vendor/``: three.js r147 (``three.min.js``, ``GLTFLoader.js``,
  ``OrbitControls.js`` and its licence), copied from the Node tools that
  set-up installs into ``.tools/node_modules/three``.

The page sets ``data-status`` on ``<body>`` to ``ready`` once every model is
drawn (``error: ...`` if one fails), which the tests read in headless
Chromium.

``transplant viewer`` writes one from the command line (see ``--help``).
"""

from __future__ import annotations

import base64
import html
import json
import os
import shutil
from pathlib import Path
from typing import NamedTuple, Sequence

from ..io.meshio import atomic_path

__all__ = ["Model", "THREE_FILES", "find_three", "write_viewer"]

THREE_FILES = ("build/three.min.js", "examples/js/loaders/GLTFLoader.js", "examples/js/controls/OrbitControls.js", "LICENSE")


class Model(NamedTuple):
    """One view of the page.

    Attributes
    ----------
    name : str
        Title shown above the view.
    glb : str
        Path of the ``.glb`` (morph-target animation, :mod:`transplant.export.animation`).
    caption : str
        Text shown under the view.
    """

    name: str
    glb: str
    caption: str = ""


def find_three(three_dir: str | os.PathLike | None = None) -> Path:
    """The three.js package directory: ``three_dir``, ``$TRANSPLANT_THREE_DIR`` or ``<checkout>/.tools/node_modules/three``.

    Raises
    ------
    ValueError
        When a needed file is missing; the message says how to install it.
    """
    d = Path(three_dir or os.environ.get("TRANSPLANT_THREE_DIR") or Path(__file__).resolve().parents[3] / ".tools" / "node_modules" / "three")
    missing = [f for f in THREE_FILES if not (d / f).is_file()]
    if missing:
        raise ValueError(
            f"three.js not found in {d} (missing {', '.join(missing)}); run `bash scripts/system-packages.sh` "
            "(part of make setup) to install it from npm, or pass its directory"
        )
    return d


_PAGE = """<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>{title}</title>
<style>
 body {{ margin: 0; font: 14px sans-serif; background: #f4f4f4; color: #222; }}
 header {{ padding: 8px 12px; display: flex; gap: 12px; align-items: center; }}
 #grid {{ display: grid; grid-template-columns: repeat({cols}, 1fr); gap: 8px; padding: 0 12px 12px; }}
 .cell h2 {{ font-size: 14px; margin: 4px 0; }}
 .cell canvas {{ width: 100%; height: 420px; display: block; background: #f4f4f4; border: 1px solid #ddd; }}
 .cell p {{ font-size: 12px; margin: 4px 0; color: #555; }}
 #time {{ flex: 1; }}
</style></head>
<body data-status="loading">
<header><strong>{title}</strong><button id="play">pause</button><input id="time" type="range" min="0" max="1000" value="0"><span id="label"></span></header>
<div id="grid"></div>
<script src="vendor/three.min.js"></script>
<script src="vendor/GLTFLoader.js"></script>
<script src="vendor/OrbitControls.js"></script>
<script src="models.js"></script>
<script>
"use strict";
const views = [];
let playing = true, t = 0, duration = 0, last = null, fps = {fps};
function bytes(b64) {{ const s = atob(b64), a = new Uint8Array(s.length); for (let i = 0; i < s.length; i++) a[i] = s.charCodeAt(i); return a.buffer; }}
// bounding box of every frame: the base positions plus each (relative) morph target
function framesBox(root) {{
  root.updateMatrixWorld(true);
  const box = new THREE.Box3(), p = new THREE.Vector3();
  root.traverse((o) => {{
    if (!o.isMesh) return;
    const pos = o.geometry.attributes.position, morphs = o.geometry.morphAttributes.position || [];
    for (let i = 0; i < pos.count; i++) {{
      p.fromBufferAttribute(pos, i).applyMatrix4(o.matrixWorld); box.expandByPoint(p);
      for (const m of morphs) {{
        p.set(pos.getX(i) + m.getX(i), pos.getY(i) + m.getY(i), pos.getZ(i) + m.getZ(i)).applyMatrix4(o.matrixWorld); box.expandByPoint(p);
      }}
    }}
  }});
  return box;
}}
function addView(model) {{
  return new Promise((resolve, reject) => {{
    const cell = document.createElement("div"); cell.className = "cell";
    const h = document.createElement("h2"); h.textContent = model.name;
    const canvas = document.createElement("canvas");
    const p = document.createElement("p"); p.textContent = model.caption;
    cell.append(h, canvas, p); document.getElementById("grid").append(cell);
    const renderer = new THREE.WebGLRenderer({{ canvas, antialias: true, preserveDrawingBuffer: true }});
    renderer.setClearColor(0xf4f4f4);
    const scene = new THREE.Scene();
    scene.add(new THREE.HemisphereLight(0xffffff, 0x555555, 0.55));
    const sun = new THREE.DirectionalLight(0xffffff, 0.6); sun.position.set(1, 2, 3); scene.add(sun);
    const camera = new THREE.PerspectiveCamera(35, 1, 0.001, 1000);
    new THREE.GLTFLoader().parse(bytes(model.glb), "", (gltf) => {{
      scene.add(gltf.scene);
      const box = framesBox(gltf.scene), c = box.getCenter(new THREE.Vector3()), r = box.getSize(new THREE.Vector3()).length();
      camera.position.copy(c).add(new THREE.Vector3(0.6, 0.35, 1).normalize().multiplyScalar(0.5 * r / Math.sin(THREE.MathUtils.degToRad(camera.fov / 2)) * 0.85));
      camera.near = r / 100; camera.far = r * 100; camera.updateProjectionMatrix();
      const controls = new THREE.OrbitControls(camera, canvas); controls.target.copy(c); controls.update();
      const mixer = new THREE.AnimationMixer(gltf.scene);
      if (gltf.animations.length) {{ mixer.clipAction(gltf.animations[0]).play(); duration = Math.max(duration, gltf.animations[0].duration); }}
      views.push({{ renderer, scene, camera, mixer, canvas }});
      resolve();
    }}, (err) => reject(err));
  }});
}}
function draw() {{
  for (const v of views) {{
    const w = v.canvas.clientWidth, h = v.canvas.clientHeight;
    if (v.canvas.width !== w || v.canvas.height !== h) {{ v.renderer.setSize(w, h, false); v.camera.aspect = w / h; v.camera.updateProjectionMatrix(); }}
    v.mixer.setTime(t); v.renderer.render(v.scene, v.camera);
  }}
  document.getElementById("label").textContent = "frame " + Math.round(t * fps) + " (" + t.toFixed(2) + " s)";
  document.getElementById("time").value = duration ? Math.round(1000 * t / duration) : 0;
}}
function loop(now) {{
  if (playing && last !== null && duration > 0) t = (t + (now - last) / 1000) % (duration + 1 / fps);
  last = now; draw(); requestAnimationFrame(loop);
}}
document.getElementById("play").onclick = (e) => {{ playing = !playing; e.target.textContent = playing ? "pause" : "play"; }};
document.getElementById("time").oninput = (e) => {{ playing = false; document.getElementById("play").textContent = "play"; t = duration * e.target.value / 1000; draw(); }};
Promise.all(TRANSPLANT_MODELS.map(addView)).then(() => {{
  const start = new URLSearchParams(location.search).get("t");
  if (start !== null) {{ t = parseFloat(start); playing = false; document.getElementById("play").textContent = "play"; }}
  draw(); document.body.dataset.status = "ready"; requestAnimationFrame(loop);
}}).catch((err) => {{ document.body.dataset.status = "error: " + err; }});
</script>
</body></html>
"""


def write_viewer(models: Sequence[Model], out_dir: str | os.PathLike, fps: float = 25.0, title: str = "transplant: animations", three_dir: str | os.PathLike | None = None) -> Path:
    """Write the viewer directory and return the path of its ``index.html``.

    Parameters
    ----------
    models : sequence of Model
        Shown left to right, e.g. the reconstructed source, then each target.
    out_dir : path-like
    fps : float
        Frame rate of the glb animations (for the frame counter).
    title : str
    three_dir : path-like, optional
        three.js package directory (see :func:`find_three`).

    Raises
    ------
    ValueError
        No models, a missing glb file, or three.js not installed.
    """
    if not models:
        raise ValueError("the viewer needs at least one model")
    for m in models:
        p = Path(m.glb)
        if not p.is_file() or p.stat().st_size == 0:
            raise ValueError(f"glb file {p} of model {m.name!r} does not exist or is empty; run the export stage first")
    three = find_three(three_dir)
    out = Path(out_dir)
    (out / "vendor").mkdir(parents=True, exist_ok=True)
    for f in THREE_FILES:
        name = "three-LICENSE" if f == "LICENSE" else Path(f).name
        shutil.copyfile(three / f, out / "vendor" / name)
    payload = [{"name": m.name, "caption": m.caption, "glb": base64.b64encode(Path(m.glb).read_bytes()).decode("ascii")} for m in models]
    with atomic_path(out / "models.js") as tmp:
        Path(tmp).write_text("window.TRANSPLANT_MODELS = " + json.dumps(payload) + ";\n")
    page = _PAGE.format(title=html.escape(title), cols=min(len(models), 3), fps=float(fps))
    with atomic_path(out / "index.html") as tmp:
        Path(tmp).write_text(page)
    return out / "index.html"
