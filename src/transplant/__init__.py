"""transplant: animation transplantation from range scans onto a target mesh.

An implementation of Süßmuth, Zollhöfer & Greiner, "Animation
Transplantation", Computer Animation and Virtual Worlds 21 (2010).
"""

__version__ = "0.1.0"
