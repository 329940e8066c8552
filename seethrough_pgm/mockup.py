"""Old import path of :mod:`seethrough_pgm.world.mockup`, kept for users' scripts."""
import sys

from seethrough_pgm.world import mockup as _module

sys.modules[__name__] = _module
