"""Old import path of :mod:`seethrough_pgm.world.visualize`, kept for users' scripts."""
import sys

from seethrough_pgm.world import visualize as _module

sys.modules[__name__] = _module
