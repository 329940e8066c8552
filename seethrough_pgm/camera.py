"""Old import path of :mod:`seethrough_pgm.world.camera`, kept for users' scripts."""
import sys

from seethrough_pgm.world import camera as _module

sys.modules[__name__] = _module
