"""Old import path of :mod:`seethrough_pgm.objects.prior`, kept for users' scripts."""
import sys

from seethrough_pgm.objects import prior as _module

sys.modules[__name__] = _module
