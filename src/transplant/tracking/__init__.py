"""Animation reconstruction (paper Sec. 2): the template tracker, in parts.

* :mod:`.tracker`: :class:`Tracker`, one frame per :meth:`Tracker.step`, and
  :func:`track_sequence`;
* :mod:`.start`: the choice of a frame's start (previous result,
  prediction, coarse stage);
* :mod:`.solver`: the per-frame ARAP + point-to-plane flip-flop (Eqs. 1-5);
* :mod:`.check`: the frame's check and repair;
* :mod:`.result`: :class:`TrackResult`.
"""

from .result import TrackResult
from .tracker import Tracker, track_sequence

__all__ = ["Tracker", "TrackResult", "track_sequence"]
