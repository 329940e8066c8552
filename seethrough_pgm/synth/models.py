"""Old import path of :mod:`seethrough_pgm.objects.models`, kept for users' scripts."""
import sys

from seethrough_pgm.objects import models as _module

sys.modules[__name__] = _module
