"""The successive-linearization MPC.

``plant`` is imported first: it points numba's cache for both packages' compiled code at one
directory keyed by their sources (plant/__init__.py).
"""

import plant  # noqa: F401
