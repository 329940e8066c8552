"""Old import path of :mod:`seethrough_pgm.world.boxes`, kept for users' scripts."""
import sys

from seethrough_pgm.world import boxes as _module

sys.modules[__name__] = _module
