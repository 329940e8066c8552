"""Old import path of :mod:`seethrough_pgm.inference.config`, kept for users' scripts."""
import sys

from seethrough_pgm.inference import config as _module

sys.modules[__name__] = _module
