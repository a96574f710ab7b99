"""The report's picture page: images with their captions, and links to viewer pages.

Report pieces (:mod:`transplant.report.render`, :mod:`transplant.report.plots`) record
each image's caption with :func:`record_caption` in ``captions.json`` beside
the image (a map of file name to text). :func:`write_gallery` collects the
images and those captions into one HTML page with relative links, so the
page works wherever the report directory is copied, and refuses a missing
or empty image.

``transplant gallery`` writes one from the command line (see ``--help``).
"""

from __future__ import annotations

import html
import json
import os
from pathlib import Path
from typing import Sequence

from ..io.meshio import atomic_path

__all__ = ["record_caption", "read_caption", "write_gallery", "gallery_images"]


def record_caption(image: str | os.PathLike, caption: str) -> None:
    """Store ``caption`` for ``image`` in ``captions.json`` beside it (other entries are kept)."""
    image = Path(image)
    store = image.parent / "captions.json"
    data = json.loads(store.read_text()) if store.is_file() else {}
    data[image.name] = caption
    with atomic_path(store) as tmp:
        Path(tmp).write_text(json.dumps(data, indent=2, sort_keys=True))


def read_caption(image: str | os.PathLike) -> str:
    """The caption recorded for ``image``, or ``''``."""
    store = Path(image).parent / "captions.json"
    return json.loads(store.read_text()).get(Path(image).name, "") if store.is_file() else ""


def write_gallery(out_html: str | os.PathLike, images: Sequence[str | os.PathLike], links: Sequence[tuple] = (), title: str = "transplant report") -> Path:
    """Write an HTML page showing ``images`` with their recorded captions.

    Parameters
    ----------
    out_html : path-like
    images : sequence of path-like
        PNG files; each is shown with the caption :func:`read_caption` finds.
    links : sequence of (title, href path, caption)
        Further pages, e.g. the viewer.
    title : str

    Returns
    -------
    Path
        ``out_html``.

    Raises
    ------
    ValueError
        An image or linked page that is missing or empty (the message names
        it).
    """
    out = Path(out_html)
    parts = [f"<!doctype html><html lang='en'><head><meta charset='utf-8'><title>{html.escape(title)}</title>",
             "<style>body{font:14px sans-serif;max-width:1100px;margin:auto;padding:12px}figure{margin:16px 0}"
             "img{max-width:100%;border:1px solid #ddd}figcaption{color:#444;font-size:13px}</style></head><body>",
             f"<h1>{html.escape(title)}</h1>"]
    for name, href, caption in links:
        p = Path(href)
        if not p.is_file() or p.stat().st_size == 0:
            raise ValueError(f"linked page {p} ({name}) does not exist or is empty; write it before the gallery")
        rel = os.path.relpath(p, out.parent)
        parts.append(f"<p><a href='{html.escape(rel)}'>{html.escape(name)}</a>: {html.escape(caption)}</p>")
    for img in images:
        p = Path(img)
        if not p.is_file() or p.stat().st_size == 0:
            raise ValueError(f"report image {p} does not exist or is empty; run the step that renders it first")
        rel = os.path.relpath(p, out.parent)
        parts.append(f"<figure><img src='{html.escape(rel)}' alt='{html.escape(p.stem)}'><figcaption>{html.escape(read_caption(p))}</figcaption></figure>")
    parts.append("</body></html>")
    with atomic_path(out) as tmp:
        Path(tmp).write_text("\n".join(parts))
    return out


def gallery_images(page: str | os.PathLike) -> list[Path]:
    """Paths of every ``<img src>`` of an HTML page, resolved against its directory."""
    from html.parser import HTMLParser

    srcs: list[str] = []

    class _P(HTMLParser):
        def handle_starttag(self, tag, attrs):
            if tag == "img":
                srcs.extend(v for k, v in attrs if k == "src" and v)

    _P().feed(Path(page).read_text())
    return [Path(page).parent / s for s in srcs]
