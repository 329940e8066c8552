"""Old import path of :mod:`seethrough_pgm.objects.template`, kept for users' scripts."""
import sys

from seethrough_pgm.objects import template as _module

sys.modules[__name__] = _module
