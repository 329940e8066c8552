"""Old import path of :mod:`seethrough_pgm.world.schema`, kept for users' scripts."""
import sys

from seethrough_pgm.world import schema as _module

sys.modules[__name__] = _module
