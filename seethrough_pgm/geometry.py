"""Old import path of :mod:`seethrough_pgm.world.geometry`, kept for users' scripts."""
import sys

from seethrough_pgm.world import geometry as _module

sys.modules[__name__] = _module
