"""Animation reconstruction (paper Sec. 2): the template tracker, in parts.

* :mod:`.tracker`: :class:`Tracker`, one frame per :meth:`Tracker.step`, and
  :func:`track_sequence`;
* :mod:`.start`: the choice of a frame's start (previous result,
  prediction, coarse stage);
* :mod:`.solver`: the per-frame ARAP + point-to-plane flip-flop (Eqs. 1-5);
* :mod:`.check`: the frame's check and repair;
* :mod:`.result`: :class:`TrackResult`.
* :mod:`.template`: the template mesh from the first scan (:func:`build_template`).

The names are imported on first use (PEP 562).
"""

from .._util.lazy import lazy_names

#: public name -> the module of this subpackage that defines it (imported on first use, PEP 562)
_API = {
    "TrackResult": "result",
    "Tracker": "tracker",
    "track_sequence": "tracker",
}

__all__ = list(_API)


__getattr__, __dir__ = lazy_names(__name__, _API)
