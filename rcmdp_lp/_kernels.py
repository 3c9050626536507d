"""Old location of the compiled worst-case kernels: they live in :mod:`rcmdp_lp.sets._kernels`.

This module is an alias (the same module object), so old imports and
attribute patches keep working.
"""

import sys

from .sets import _kernels as _impl

sys.modules[__name__] = _impl
