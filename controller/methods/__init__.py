"""Controller methods, chosen by name from a registry; a new method is one class.

The base class, the registry and the ``none`` method live in :mod:`controller.methods.base`; the
platoon methods (``1+n``, ``1+n+1``) in :mod:`controller.methods.platoon`, the vehicle-ahead models
they use in :mod:`controller.methods.prediction`, SUMO's GLOSA baseline in
:mod:`controller.methods.glosa`. Importing this package registers all of them. Options: docs/methods.md.
"""

from controller.methods.base import (Method, MethodContext, NoneMethod, available_methods, create_method,
                                     get_method, register_method)
from controller.methods import glosa as _glosa, platoon as _platoon  # noqa: F401  (register themselves)

__all__ = ["Method", "MethodContext", "NoneMethod", "available_methods", "create_method", "get_method",
           "register_method"]
